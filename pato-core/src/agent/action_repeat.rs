//! A learned method deciding once every `k` control steps (`model.action_repeat`): the
//! decision's motion is spread evenly over its `k` steps and its gripper command held, as the
//! policies learned it from D_pre at that rate (`Episode::at_decision_rate`). The robot then
//! moves at D_pre's pace while every network keeps the horizon it was designed for.

use super::{Agent, AgentDecision, SessionLearning};
use crate::Error;
use crate::config::Method;
use crate::data::Episode;

/// A decision still running on one robot: what each of its steps sends, and how many remain.
struct Held {
    decision: AgentDecision,
    remaining: usize,
}

pub struct ActionRepeat {
    inner: Box<dyn Agent>,
    steps: usize,
    continuous: usize,
    held: Vec<Option<Held>>,
}

impl ActionRepeat {
    /// `inner` deciding every `steps` control steps; `inner` itself at one step per decision.
    /// The first `continuous` action dimensions are motion (split over the steps), the rest held.
    pub fn wrap(inner: Box<dyn Agent>, steps: usize, continuous: usize) -> Box<dyn Agent> {
        if steps <= 1 {
            return inner;
        }
        Box::new(Self { inner, steps, continuous, held: vec![] })
    }

    fn holding(&self, robot: usize) -> bool {
        self.held.get(robot).is_some_and(Option::is_some)
    }

    fn drop_held(&mut self, robot: usize) {
        if let Some(h) = self.held.get_mut(robot) {
            *h = None;
        }
    }

    /// One step's share of a decision's action.
    fn per_step(&self, action: &[f32]) -> Vec<f32> {
        action.iter().enumerate().map(|(j, &a)| if j < self.continuous { a / self.steps as f32 } else { a }).collect()
    }
}

impl Agent for ActionRepeat {
    fn method(&self) -> Method {
        self.inner.method()
    }

    fn restart(&mut self, robot: usize) {
        self.drop_held(robot);
        self.inner.restart(robot);
    }

    fn check_handbacks(&mut self, robots: &[(usize, &[f32])]) -> Vec<Option<super::HandbackCheck>> {
        self.inner.check_handbacks(robots)
    }

    fn resume(&mut self, robot: usize, observation: &[f32]) -> bool {
        self.drop_held(robot);
        self.inner.resume(robot, observation)
    }

    fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
        // Robots between decisions take their next step; the others decide in one batch.
        let deciding: Vec<(usize, &[f32])> = robots.iter().copied().filter(|&(r, _)| !self.holding(r)).collect();
        let mut decided = self.inner.decide(&deciding).into_iter();
        let mut out = Vec::with_capacity(robots.len());
        for &(robot, _) in robots {
            if self.held.len() <= robot {
                self.held.resize_with(robot + 1, || None);
            }
            if let Some(h) = self.held[robot].as_mut() {
                h.remaining -= 1;
                out.push(h.decision.clone());
                if h.remaining == 0 {
                    self.held[robot] = None;
                }
                continue;
            }
            let mut d = decided.next().expect("the inner agent decides for every robot it is given");
            if let Some(action) = d.action.take() {
                d.action = Some(self.per_step(&action));
                self.held[robot] = Some(Held { decision: d.clone(), remaining: self.steps - 1 });
            }
            out.push(d);
        }
        out
    }

    fn takes_back(&mut self, robot: usize, observation: &[f32], operator_action: &[f32]) -> Option<bool> {
        // The policy proposes a whole decision's motion: compare it with as many operator steps.
        let decision: Vec<f32> = operator_action.iter().enumerate().map(|(j, &a)| if j < self.continuous { a * self.steps as f32 } else { a }).collect();
        self.inner.takes_back(robot, observation, &decision)
    }

    fn robot_gated_handback(&self) -> bool {
        self.inner.robot_gated_handback()
    }

    fn accepts_handback(&self) -> bool {
        self.inner.accepts_handback()
    }

    fn episode_ended(&mut self, robot: usize, episode: &Episode) -> Result<(), Error> {
        self.drop_held(robot);
        self.inner.episode_ended(robot, &episode.at_decision_rate(self.steps, self.continuous))
    }

    fn session_learning(&self) -> Option<SessionLearning> {
        self.inner.session_learning()
    }

    fn tuned_thresholds(&self) -> Option<(crate::assist::Gate, usize)> {
        self.inner.tuned_thresholds()
    }

    fn models_label(&self, robot: usize) -> Option<super::ModelsLabel> {
        self.inner.models_label(robot)
    }
}

#[cfg(test)]
mod tests {
    use std::cell::Cell;
    use std::rc::Rc;

    use super::*;
    use crate::agent::RequestReason;
    use crate::data::Frame;

    /// Counts its decisions: moves +1.0 in x with the gripper closed, or asks.
    struct Counting {
        decisions: Rc<Cell<usize>>,
        ask: bool,
    }

    impl Agent for Counting {
        fn method(&self) -> Method {
            Method::PatoNoUncertainty
        }
        fn restart(&mut self, _robot: usize) {}
        fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
            self.decisions.set(self.decisions.get() + robots.len());
            let decision = || {
                if self.ask { AgentDecision::ask(RequestReason::UnseenState, None, None) } else { AgentDecision::act(vec![1.0, 1.0], Some(0.5), None) }
            };
            robots.iter().map(|_| decision()).collect()
        }
    }

    fn repeated(steps: usize, ask: bool) -> (Box<dyn Agent>, Rc<Cell<usize>>) {
        let decisions = Rc::new(Cell::new(0));
        (ActionRepeat::wrap(Box::new(Counting { decisions: Rc::clone(&decisions), ask }), steps, 1), decisions)
    }

    #[test]
    fn a_decision_runs_over_its_steps_and_a_restart_decides_again() {
        let (mut agent, decisions) = repeated(4, false);
        let obs = [0.0f32];
        for step in 0..6 {
            let d = agent.decide(&[(0, &obs), (2, &obs)]);
            assert!(d.iter().all(|d| d.action.as_deref() == Some(&[0.25, 1.0][..])), "a quarter of the motion per step, the gripper held: {d:?}");
            assert!(d.iter().all(|d| d.task_uncertainty == Some(0.5)), "the decision's signals on each of its steps");
            assert_eq!(decisions.get(), 2 * (step / 4 + 1), "two robots deciding at steps 0 and 4 (step {step})");
        }
        agent.restart(2);
        agent.decide(&[(0, &obs), (2, &obs)]);
        assert_eq!(decisions.get(), 5, "robot 2 decides again after its restart, robot 0 goes on");
    }

    #[test]
    fn an_ask_is_never_held_and_one_step_per_decision_is_the_agent_itself() {
        let (mut agent, decisions) = repeated(3, true);
        for _ in 0..5 {
            assert_eq!(agent.decide(&[(0, &[0.0])])[0].ask, Some(RequestReason::UnseenState));
        }
        assert_eq!(decisions.get(), 5, "a robot that asks decides again on its next step");
        let (mut agent, decisions) = repeated(1, false);
        for _ in 0..3 {
            assert_eq!(agent.decide(&[(0, &[0.0])])[0].action.as_deref(), Some(&[1.0, 1.0][..]));
        }
        assert_eq!(decisions.get(), 3);
    }

    /// Records what the session hands it: the operator actions it compares, the episodes it learns from.
    #[derive(Default)]
    struct Recording {
        compared: Rc<std::cell::RefCell<Vec<Vec<f32>>>>,
        learned: Rc<std::cell::RefCell<Vec<Episode>>>,
    }

    impl Agent for Recording {
        fn method(&self) -> Method {
            Method::Thriftydagger
        }
        fn restart(&mut self, _robot: usize) {}
        fn decide(&mut self, robots: &[(usize, &[f32])]) -> Vec<AgentDecision> {
            robots.iter().map(|_| AgentDecision::act(vec![1.0, 1.0], None, None)).collect()
        }
        fn takes_back(&mut self, _robot: usize, _observation: &[f32], operator_action: &[f32]) -> Option<bool> {
            self.compared.borrow_mut().push(operator_action.to_vec());
            Some(true)
        }
        fn episode_ended(&mut self, _robot: usize, episode: &Episode) -> Result<(), Error> {
            self.learned.borrow_mut().push(episode.clone());
            Ok(())
        }
    }

    #[test]
    fn the_take_back_compares_a_whole_decision_and_the_agent_learns_the_episode_at_its_decision_rate() {
        let inner = Recording::default();
        let (compared, learned) = (Rc::clone(&inner.compared), Rc::clone(&inner.learned));
        let mut agent = ActionRepeat::wrap(Box::new(inner), 4, 1);
        assert_eq!(agent.takes_back(0, &[0.0], &[0.1, 0.7]), Some(true));
        // One operator step's motion times the 4 steps of a decision; the gripper as it is.
        assert_eq!(compared.borrow()[0], vec![0.4, 0.7]);
        let frames = (0..10).map(|t| Frame::demonstration(vec![t as f32], vec![1.0, t as f32], "reach".into(), t == 9)).collect();
        agent.decide(&[(0, &[0.0])]);
        agent.episode_ended(0, &Episode { task: "stack_left".into(), seed: None, success: true, frames }).unwrap();
        let episode = &learned.borrow()[0];
        assert_eq!(episode.frames.len(), 3, "10 steps in decisions of 4: 4 + 4 + 2");
        assert_eq!((episode.frames[0].action.clone(), episode.frames[2].action.clone()), (vec![4.0, 3.0], vec![2.0, 9.0]), "motion summed, gripper as last commanded");
        assert!(episode.frames[2].done);
        // The episode's end drops the decision under way: the next step decides afresh.
        assert_eq!(agent.decide(&[(0, &[0.0])])[0].action.as_deref(), Some(&[0.25, 1.0][..]));
    }
}
