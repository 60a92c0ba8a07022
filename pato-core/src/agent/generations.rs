//! Models that change during a session (a console session whose assistant retrains in the
//! background): each robot runs the agent of the models it began its episode with, and new
//! models take over at a robot's next episode, never in the middle of one.

use std::sync::mpsc::{Receiver, TryRecvError};

use super::{Agent, AgentDecision, HandbackCheck, SessionLearning};
use crate::Error;
use crate::config::Method;
use crate::data::Episode;

/// Which models a robot's episode runs: what the page shows (`round 1`) and, where they came
/// with thresholds of their own, the gate's omega and gamma (a retraining recalibrates them).
#[derive(Debug, Clone, PartialEq)]
pub struct ModelsLabel {
    pub label: String,
    pub thresholds: Option<(f32, f32)>,
}

/// New models for the robots' next episodes: their label and a way to build their agent on
/// the session's thread (models load there, so nothing that holds them crosses threads).
pub struct NewModels {
    pub label: ModelsLabel,
    pub build: Box<dyn FnOnce() -> Result<Box<dyn Agent>, Error> + Send>,
}

pub struct Generations {
    /// Every generation still run by a robot (older ones are dropped), with its label; the last
    /// is the newest.
    agents: Vec<(usize, ModelsLabel, Box<dyn Agent>)>,
    /// The generation each robot runs (the newest for a robot not seen yet).
    robots: Vec<usize>,
    next: usize,
    incoming: Receiver<NewModels>,
    /// A generation that could not be built: said once, and the models in use stay.
    pub failures: Vec<String>,
}

impl Generations {
    /// `first`: the session's own models, whose thresholds the page has from the start.
    pub fn new(label: impl Into<String>, first: Box<dyn Agent>, incoming: Receiver<NewModels>) -> Self {
        Self { agents: vec![(0, ModelsLabel { label: label.into(), thresholds: None }, first)], robots: vec![], next: 1, incoming, failures: vec![] }
    }

    fn newest(&self) -> usize {
        self.agents.last().expect("one generation at least").0
    }

    fn generation(&mut self, robot: usize) -> usize {
        if self.robots.len() <= robot {
            let newest = self.newest();
            self.robots.resize(robot + 1, newest);
        }
        self.robots[robot]
    }

    fn agent(&mut self, robot: usize) -> &mut Box<dyn Agent> {
        let g = self.generation(robot);
        &mut self.agents.iter_mut().find(|a| a.0 == g).expect("a robot's generation is kept").2
    }

    /// Builds what arrived since the last look.
    fn receive(&mut self) {
        loop {
            match self.incoming.try_recv() {
                Ok(models) => match (models.build)() {
                    Ok(agent) => {
                        self.agents.push((self.next, models.label, agent));
                        self.next += 1;
                    }
                    Err(e) => self.failures.push(format!("{}: {e}; the models in use stay", models.label.label)),
                },
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
            }
        }
    }

    /// Drops the generations no robot runs any more (never the newest).
    fn drop_unused(&mut self) {
        let newest = self.newest();
        let robots = &self.robots;
        self.agents.retain(|a| a.0 == newest || robots.contains(&a.0));
    }
}

impl Agent for Generations {
    fn method(&self) -> Method {
        self.agents.last().expect("one generation at least").2.method()
    }

    fn restart(&mut self, robot: usize) {
        self.agent(robot).restart(robot)
    }

    fn resume(&mut self, robot: usize, observation: &[f32]) -> bool {
        self.agent(robot).resume(robot, observation)
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        self.receive();
        let mut out: Vec<Option<AgentDecision>> = vec![None; robots.len()];
        // One batch per generation, in the robots' order within it.
        let gens: Vec<usize> = robots.iter().map(|r| self.generation(r.0)).collect();
        let mut seen: Vec<usize> = gens.clone();
        seen.sort_unstable();
        seen.dedup();
        for g in seen {
            let index: Vec<usize> = (0..robots.len()).filter(|&i| gens[i] == g).collect();
            let batch: Vec<(usize, &[f32])> = index.iter().map(|&i| robots[i]).collect();
            let agent = &mut self.agents.iter_mut().find(|a| a.0 == g).expect("kept").2;
            for (i, d) in index.into_iter().zip(agent.decide(&batch)) {
                out[i] = Some(d);
            }
        }
        out.into_iter().map(|d| d.expect("every robot decided")).collect()
    }

    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<HandbackCheck>> {
        robots.iter().map(|&(robot, obs)| self.agent(robot).check_handbacks(&[(robot, obs)]).swap_remove(0)).collect()
    }

    fn takes_back(&mut self, robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        self.agent(robot).takes_back(robot, observation, operator_action)
    }

    fn robot_gated_handback(&self) -> bool {
        self.agents.last().expect("one generation at least").2.robot_gated_handback()
    }

    fn accepts_handback(&self) -> bool {
        self.agents.last().expect("one generation at least").2.accepts_handback()
    }

    /// The episode's own models learn from it; its next one runs the newest.
    fn episode_ended(&mut self, robot: usize, episode: &Episode) -> Result<(), Error> {
        let result = self.agent(robot).episode_ended(robot, episode);
        self.receive();
        let newest = self.newest();
        self.robots[robot] = newest;
        self.drop_unused();
        result
    }

    fn session_learning(&self) -> Option<SessionLearning> {
        self.agents.last().expect("one generation at least").2.session_learning()
    }

    fn tuned_thresholds(&self) -> Option<(crate::assist::Gate, usize)> {
        self.agents.last().expect("one generation at least").2.tuned_thresholds()
    }

    fn models_label(&self, robot: usize) -> Option<ModelsLabel> {
        let g = self.robots.get(robot).copied().unwrap_or_else(|| self.newest());
        self.agents.iter().find(|a| a.0 == g).map(|a| a.1.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Acts with its own number as the action, so a decision says which models made it.
    struct Numbered(f32);

    impl Agent for Numbered {
        fn method(&self) -> Method {
            Method::Pato
        }
        fn restart(&mut self, _robot: usize) {}
        fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
            robots.iter().map(|_| AgentDecision::act(vec![self.0], None, None)).collect()
        }
    }

    fn numbered(n: f32) -> NewModels {
        NewModels { label: ModelsLabel { label: format!("round {n}"), thresholds: Some((n, 2.0 * n)) }, build: Box::new(move || Ok(Box::new(Numbered(n)) as Box<dyn Agent>)) }
    }

    fn acted(agent: &mut Generations, robots: &[usize]) -> Vec<f32> {
        let obs = [0.0f32];
        let batch: Vec<(usize, &[f32])> = robots.iter().map(|&r| (r, &obs[..])).collect();
        agent.decide(&batch).into_iter().map(|d| d.action.unwrap()[0]).collect()
    }

    fn label(agent: &Generations, robot: usize) -> (String, Option<(f32, f32)>) {
        let l = agent.models_label(robot).unwrap();
        (l.label, l.thresholds)
    }

    fn episode() -> Episode {
        Episode { task: "t".into(), seed: None, success: true, frames: vec![] }
    }

    #[test]
    fn new_models_take_over_each_robot_at_its_next_episode_never_mid_episode() {
        let (send, receive) = std::sync::mpsc::channel();
        let mut agent = Generations::new("D_pre", Box::new(Numbered(0.0)), receive);
        assert_eq!(acted(&mut agent, &[0, 1]), [0.0, 0.0]);
        send.send(numbered(1.0)).unwrap();
        // Both robots are mid-episode: they keep the models they began it with.
        assert_eq!(acted(&mut agent, &[0, 1]), [0.0, 0.0]);
        assert_eq!(label(&agent, 1), ("D_pre".into(), None));
        agent.episode_ended(1, &episode()).unwrap();
        assert_eq!(acted(&mut agent, &[0, 1]), [0.0, 1.0], "robot 1's next episode runs round 1's");
        assert_eq!((label(&agent, 0), label(&agent, 1)), (("D_pre".into(), None), ("round 1".into(), Some((1.0, 2.0)))), "round 1's thresholds come with its models");
        send.send(numbered(2.0)).unwrap();
        agent.episode_ended(0, &episode()).unwrap();
        assert_eq!(acted(&mut agent, &[0, 1]), [2.0, 1.0]);
        assert_eq!(agent.agents.len(), 2, "D_pre's models are dropped once no robot runs them");
        // A robot first seen now starts with the newest.
        assert_eq!(acted(&mut agent, &[2]), [2.0]);
    }

    #[test]
    fn models_that_fail_to_load_leave_the_models_in_use() {
        let (send, receive) = std::sync::mpsc::channel();
        let mut agent = Generations::new("D_pre", Box::new(Numbered(0.0)), receive);
        send.send(NewModels { label: ModelsLabel { label: "round 1".into(), thresholds: None }, build: Box::new(|| Err(Error::NoRobots)) }).unwrap();
        agent.episode_ended(0, &episode()).unwrap();
        assert_eq!(acted(&mut agent, &[0]), [0.0]);
        assert_eq!(agent.failures.len(), 1, "{:?}", agent.failures);
    }
}
