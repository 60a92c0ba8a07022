//! How the hierarchical agents execute a skill: it lasts L steps, and each step the ensemble's
//! mean next action toward its subgoal is computed from the current state (closed loop; the
//! paper's pi_LL(a_t | s_t, s_g)). By default the skill keeps the latent z its subgoal was
//! decoded from and decodes the subgoal again from each new state, so the subgoal stays H steps
//! ahead as in training (`SubgoalTracking`). A new z, and the gate's decision, come at every
//! skill boundary (or every step, by the gate's schedule).

use burn::prelude::*;

use super::{AgentDecision, RequestReason};
use crate::assist::SubgoalTracking;
use crate::assistive_policy::AssistivePolicy;

/// What a hierarchical agent decides at a skill boundary for one robot.
pub struct Boundary {
    /// The normalised subgoal `[1, state]` the first action heads for.
    pub goal: Tensor<2>,
    /// The prior sample `goal` was decoded from, `[latent]`.
    pub latent: Vec<f32>,
    /// The first action toward it.
    pub action: Vec<f32>,
    pub task_uncertainty: Option<f32>,
    pub policy_uncertainty: Option<f32>,
    pub ask: Option<RequestReason>,
}

#[derive(Debug, Clone, Default)]
struct Skill {
    /// The normalised subgoal decoded at the boundary, `[state]`.
    goal: Option<Vec<f32>>,
    latent: Vec<f32>,
    left: usize,
    task_uncertainty: Option<f32>,
    policy_uncertainty: Option<f32>,
}

impl Skill {
    /// The skill a boundary starts, and the boundary's first action.
    fn from_boundary(b: Boundary, left: usize) -> (Self, Vec<f32>) {
        let goal = b.goal.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 tensor");
        (Self { goal: Some(goal), latent: b.latent, left, task_uncertainty: b.task_uncertainty, policy_uncertainty: b.policy_uncertainty }, b.action)
    }
}

#[derive(Debug, Clone)]
pub struct SkillRunner {
    horizon: usize,
    every_step: bool,
    robots: Vec<Skill>,
}

impl SkillRunner {
    pub fn new(horizon: usize, every_step: bool) -> Self {
        Self { horizon, every_step, robots: vec![] }
    }

    fn skill(&mut self, robot: usize) -> &mut Skill {
        if self.robots.len() <= robot {
            self.robots.resize_with(robot + 1, Skill::default);
        }
        &mut self.robots[robot]
    }

    /// The robot's skill ends now: the next decision is a boundary.
    pub fn clear(&mut self, robot: usize) {
        *self.skill(robot) = Skill::default();
    }

    /// Starts a skill from a boundary decided outside `decide` (when control comes back).
    pub fn begin(&mut self, robot: usize, b: Boundary) {
        let horizon = self.horizon;
        // The first action is recomputed by the next `decide`, from the state it meets.
        *self.skill(robot) = Skill::from_boundary(b, horizon).0;
    }

    /// Decides for every robot: boundaries through `boundary` (one batch), the others by one
    /// closed-loop step toward their kept subgoal (one batch).
    pub fn decide(&mut self, policy: &AssistivePolicy, robots: &[(usize, &[f32])], boundary: impl FnOnce(&[&[f32]]) -> Vec<Boundary>) -> Vec<AgentDecision> {
        let every_step = self.every_step;
        let (mut at_boundary, mut continuing) = (vec![], vec![]);
        for (i, &(robot, _)) in robots.iter().enumerate() {
            let s = self.skill(robot);
            if every_step || s.left == 0 || s.goal.is_none() { at_boundary.push(i) } else { continuing.push(i) }
        }
        let mut out: Vec<Option<AgentDecision>> = vec![None; robots.len()];
        if !continuing.is_empty() {
            let observations: Vec<&[f32]> = continuing.iter().map(|&i| robots[i].1).collect();
            let running = |i: usize| &self.robots[robots[i].0];
            let goals: Vec<f32> = match policy.subgoal_tracking {
                SubgoalTracking::Latent => {
                    let latents: Vec<f32> = continuing.iter().flat_map(|&i| running(i).latent.iter().copied()).collect();
                    policy.subgoals_from_latents(&observations, &latents)
                }
                SubgoalTracking::State => continuing.iter().flat_map(|&i| running(i).goal.clone().expect("a running skill has a goal")).collect(),
            };
            let plans = policy.plans_raw(&observations, &goals, 1);
            for (&i, plan) in continuing.iter().zip(plans) {
                let s = self.skill(robots[i].0);
                s.left -= 1;
                let action = plan.mean_actions().swap_remove(0);
                out[i] = Some(AgentDecision::act(action, s.task_uncertainty, s.policy_uncertainty));
            }
        }
        if !at_boundary.is_empty() {
            let observations: Vec<&[f32]> = at_boundary.iter().map(|&i| robots[i].1).collect();
            let horizon = self.horizon;
            for (&i, b) in at_boundary.iter().zip(boundary(&observations)) {
                let s = self.skill(robots[i].0);
                out[i] = Some(match b.ask {
                    Some(reason) => {
                        *s = Skill::default();
                        AgentDecision::ask(reason, b.task_uncertainty, b.policy_uncertainty)
                    }
                    None => {
                        // The boundary's own step is the skill's first.
                        let (skill, action) = Skill::from_boundary(b, horizon.saturating_sub(1));
                        *s = skill;
                        AgentDecision::act(action, s.task_uncertainty, s.policy_uncertainty)
                    }
                });
            }
        }
        out.into_iter().map(|d| d.expect("every robot decided")).collect()
    }
}
