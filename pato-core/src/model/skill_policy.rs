//! The subgoal-reaching policy pi_LL(a_t..a_{t+L-1} | s_t, s_g) and its ensemble, batched over the
//! K members: state and goal each through an input MLP (256 x 3), concatenated, an LSTM with 256
//! hidden units unrolled for the L steps of a skill, and an output MLP (256 x 3) per step.
//!
//! The LSTM's input is the same at every step (the embedded state and goal), so its input
//! projection is computed once per sequence; the sequence is carried by the recurrent state.
//! The unroll is one fused op with a hand-written backward pass (`fused_lstm`).
//! Each step outputs the delta end-effector position (normalised) and, for an action with a
//! gripper, two gripper logits (open, close).

use burn::module::Param;
use burn::prelude::*;
use burn::tensor::activation::log_softmax;

use super::ensemble_mlp::{EnsembleMlp, EnsembleMlpConfig, kaiming};

/// Gripper classes: index 0 = open, 1 = close.
pub const GRIPPER_CLASSES: usize = 2;

#[derive(Config, Debug)]
pub struct SkillEnsembleConfig {
    /// K, the number of ensemble members.
    #[config(default = "crate::config::ModelConfig::default().ensemble_size")]
    pub members: usize,
    pub state_size: usize,
    /// Continuous action dimensions (delta end-effector position).
    pub continuous_actions: usize,
    /// L, the skill horizon: actions predicted per subgoal.
    pub horizon: usize,
    #[config(default = "crate::config::SkillModelConfig::default().mlp_width")]
    pub mlp_width: usize,
    #[config(default = "crate::config::SkillModelConfig::default().mlp_depth")]
    pub mlp_depth: usize,
    #[config(default = "crate::config::SkillModelConfig::default().lstm_hidden")]
    pub lstm_hidden: usize,
    #[config(default = true)]
    pub batch_norm: bool,
    /// Whether the action ends in a gripper command, which gets two logits per step.
    #[config(default = true)]
    pub gripper: bool,
}

#[derive(Module, Debug)]
pub struct SkillEnsemble {
    pub state_mlp: EnsembleMlp,
    pub goal_mlp: EnsembleMlp,
    /// `[K, 2 * width, 4 * hidden]`, gates in the order input, forget, cell, output.
    pub lstm_input: Param<Tensor<3>>,
    /// `[K, hidden, 4 * hidden]`
    pub lstm_recurrent: Param<Tensor<3>>,
    /// `[K, 1, 4 * hidden]`
    pub lstm_bias: Param<Tensor<3>>,
    pub output_mlp: EnsembleMlp,
    pub horizon: usize,
    pub hidden: usize,
    pub continuous_actions: usize,
    /// `GRIPPER_CLASSES`, or 0 for an action without a gripper.
    pub gripper_classes: usize,
}

impl SkillEnsembleConfig {
    pub fn init(&self, device: &Device) -> SkillEnsemble {
        let (k, w, h) = (self.members, self.mlp_width, self.lstm_hidden);
        let gripper_classes = if self.gripper { GRIPPER_CLASSES } else { 0 };
        let mlp = |d_in, d_out| {
            EnsembleMlpConfig::new(k, d_in, d_out)
                .with_width(w)
                .with_depth(self.mlp_depth)
                .with_batch_norm(self.batch_norm)
                .init(device)
        };
        SkillEnsemble {
            state_mlp: mlp(self.state_size, w),
            goal_mlp: mlp(self.state_size, w),
            lstm_input: kaiming([k, 2 * w, 4 * h], 2 * w, 4 * h, device),
            lstm_recurrent: kaiming([k, h, 4 * h], h, 4 * h, device),
            lstm_bias: kaiming([k, 1, 4 * h], h, 4 * h, device),
            output_mlp: mlp(h, self.continuous_actions + gripper_classes),
            horizon: self.horizon,
            hidden: h,
            continuous_actions: self.continuous_actions,
            gripper_classes,
        }
    }
}

/// The members' predicted plans.
#[derive(Debug, Clone)]
pub struct SkillPlan {
    /// Normalised delta end-effector positions, `[K, batch, L, continuous]`.
    pub continuous: Tensor<4>,
    /// Gripper logits, `[K, batch, L, 2]`; none for an action without a gripper.
    pub gripper_logits: Option<Tensor<4>>,
}

impl SkillEnsemble {
    /// # Shapes
    /// - state: `[K, batch, state]` or `[1, batch, state]` (shared by all members)
    /// - goal: same as state
    /// - output: plans of `[K, batch, L, ...]`
    pub fn forward(&self, state: Tensor<3>, goal: Tensor<3>) -> SkillPlan {
        self.forward_steps(state, goal, self.horizon)
    }

    /// The first `steps` actions of each plan only (executing closed loop needs just the first).
    ///
    /// # Shapes
    /// - state, goal: as in `forward`
    /// - output: plans of `[K, batch, steps, ...]`
    pub fn forward_steps(&self, state: Tensor<3>, goal: Tensor<3>, steps: usize) -> SkillPlan {
        // Fused ops with their own backward passes (see `fused_lstm` and `fused_layer`).
        self.forward_with(state, goal, steps, false)
    }

    /// `forward` with the MLPs and the LSTM composed from burn ops: the reference the fused ops
    /// are measured against (`pato-train bench train`).
    ///
    /// # Shapes
    /// As in `forward`.
    pub fn forward_composed(&self, state: Tensor<3>, goal: Tensor<3>) -> SkillPlan {
        self.forward_with(state, goal, self.horizon, true)
    }

    fn forward_with(&self, state: Tensor<3>, goal: Tensor<3>, steps: usize, composed: bool) -> SkillPlan {
        let mlp = |m: &EnsembleMlp, x: Tensor<3>| if composed { m.forward_composed(x) } else { m.forward(x) };
        let unroll = if composed { super::fused_lstm::unroll_composed } else { super::fused_lstm::unroll };
        let embedded = Tensor::cat(vec![mlp(&self.state_mlp, state), mlp(&self.goal_mlp, goal)], 2);
        let [k, b, _] = embedded.dims();
        let h = self.hidden;
        let hidden_states = unroll(embedded, self.lstm_input.val(), self.lstm_recurrent.val(), self.lstm_bias.val(), steps);
        // [K, B, L, H] -> one batched output MLP over all steps.
        let hidden_states = hidden_states.reshape([k, b * steps, h]);
        let (c, g) = (self.continuous_actions, self.gripper_classes);
        let out = mlp(&self.output_mlp, hidden_states).reshape([k, b, steps, c + g]);
        match g {
            0 => SkillPlan { continuous: out, gripper_logits: None },
            _ => SkillPlan { continuous: out.clone().narrow(3, 0, c), gripper_logits: Some(out.narrow(3, c, g)) },
        }
    }

    /// Behavioural-cloning loss per member, summed over members: MSE on the continuous actions
    /// and cross-entropy on the gripper (none without one), both over unmasked steps only.
    ///
    /// # Shapes
    /// - plan: from `forward` with a distinct batch per member
    /// - continuous: `[K, batch, L, continuous]` targets (normalised)
    /// - gripper: `[K, batch, L, 2]` one-hot targets (none without a gripper)
    /// - mask: `[K, batch, L, 1]`, 1 where the step exists in the episode
    /// - output: `[1]` the continuous term, and `[1]` the gripper's where there is one
    pub fn loss(&self, plan: SkillPlan, continuous: Tensor<4>, gripper: Option<Tensor<4>>, mask: Tensor<4>) -> (Tensor<1>, Option<Tensor<1>>) {
        let k = continuous.dims()[0] as f64;
        let valid = mask.clone().sum().clamp_min(1.0);
        let sq = (plan.continuous - continuous).powf_scalar(2.0) * mask.clone();
        let mse = sq.sum() / (valid.clone() * self.continuous_actions as f64);
        let ce = plan.gripper_logits.zip(gripper).map(|(logits, target)| {
            let ce = (log_softmax(logits, 3) * target).sum_dim(3) * mask;
            -ce.sum() / valid
        });
        // Members are independent: the sum keeps each member's gradient the size it would have alone.
        (mse * k, ce.map(|ce| ce * k))
    }

    /// The names of the loss terms this ensemble trains on, as the manifest records them.
    pub fn loss_terms(&self) -> Vec<&'static str> {
        let mut terms = vec!["continuous_mse"];
        if self.gripper_classes > 0 {
            terms.push("gripper_cross_entropy");
        }
        terms
    }
}
