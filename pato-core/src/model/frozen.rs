//! Inference-only copies of the trained networks, for the gate's hot path.
//!
//! burn stays the training framework and the reference implementation. A gate decision is a
//! handful of small matrix products (1024 x 148 x 128 and the like) where burn's per-op
//! dispatch, allocation and batch-norm kernels cost several times the arithmetic. Here each
//! layer is one product (`small_matmul`) into a buffer pre-filled with the bias, then LeakyReLU in place; batch
//! norm (eval mode) is folded into the weights once, at load time. The results agree with the
//! burn modules to float rounding (tested beside the trained policy).

use burn::prelude::*;

use super::ensemble_mlp::{EnsembleBatchNorm, EnsembleLinear, EnsembleMlp, LEAKY_SLOPE};
use super::skill_policy::{GRIPPER_CLASSES, SkillEnsemble};
use super::subgoal_cvae::SubgoalCvae;

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32 parameters")
}

/// `c[rows, n] = x[rows, k] w[k, n] + c` (row-major, contiguous), by PATO's own products: each
/// element one fma chain from c's value, so the same numbers on every machine and for any
/// number of rows (`small_matmul`).
fn gemm_accumulate(rows: usize, k: usize, n: usize, x: &[f32], w: &[f32], c: &mut [f32]) {
    assert!(x.len() >= rows * k && w.len() >= k * n && c.len() >= rows * n, "operand sizes");
    super::small_matmul::matmul(rows, k, n, x, (k, 1), w, (n, 1), c, n, true);
}

fn leaky_relu(x: &mut [f32]) {
    let slope = LEAKY_SLOPE as f32;
    for v in x {
        if *v < 0.0 {
            *v *= slope;
        }
    }
}

/// One member's layer `y = x W + b`, batch norm folded in.
#[derive(Debug, Clone)]
pub struct FrozenLinear {
    pub d_input: usize,
    pub d_output: usize,
    /// `[d_input, d_output]`
    pub weight: Vec<f32>,
    /// `[d_output]`
    pub bias: Vec<f32>,
}

impl FrozenLinear {
    /// `rows` outputs into `out` (resized), with the bias added.
    pub fn forward(&self, x: &[f32], rows: usize, out: &mut Vec<f32>) {
        out.clear();
        for _ in 0..rows {
            out.extend_from_slice(&self.bias);
        }
        gemm_accumulate(rows, self.d_input, self.d_output, x, &self.weight, out);
    }
}

/// Member `k` of an ensemble MLP.
#[derive(Debug, Clone)]
pub struct FrozenMlp {
    pub layers: Vec<FrozenLinear>,
}

impl FrozenMlp {
    /// Every member of `mlp`, batch norm folded: `y = ((x W + b) - mu) / sqrt(var + eps) * g + beta`
    /// is `x (W s) + ((b - mu) s + beta)` with `s = g / sqrt(var + eps)` per output.
    pub fn members(mlp: &EnsembleMlp) -> Vec<FrozenMlp> {
        let members = mlp.layers[0].weight.dims()[0];
        let per_layer: Vec<Vec<FrozenLinear>> =
            mlp.layers.iter().enumerate().map(|(i, layer)| split_members(layer, mlp.norms.get(i).filter(|_| i + 1 < mlp.layers.len()))).collect();
        (0..members).map(|m| FrozenMlp { layers: per_layer.iter().map(|l| l[m].clone()).collect() }).collect()
    }

    pub fn d_input(&self) -> usize {
        self.layers[0].d_input
    }

    pub fn d_output(&self) -> usize {
        self.layers.last().expect("at least one layer").d_output
    }

    /// # Shapes
    /// - x: `[rows, d_input]`
    /// - output: `[rows, d_output]`
    pub fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let (mut a, mut b) = (Vec::new(), Vec::new());
        self.forward_from(0, x, rows, &mut a, &mut b);
        a
    }

    /// Runs layers `first..` on `x` (the input of layer `first`), leaving the output in `a`.
    fn forward_from(&self, first: usize, x: &[f32], rows: usize, a: &mut Vec<f32>, b: &mut Vec<f32>) {
        let last = self.layers.len() - 1;
        self.layers[first].forward(x, rows, a);
        if first < last {
            leaky_relu(a);
        }
        for (i, layer) in self.layers.iter().enumerate().skip(first + 1) {
            layer.forward(a, rows, b);
            if i < last {
                leaky_relu(b);
            }
            std::mem::swap(a, b);
        }
    }
}

fn split_members(layer: &EnsembleLinear, norm: Option<&EnsembleBatchNorm>) -> Vec<FrozenLinear> {
    let [k, d_in, d_out] = layer.weight.dims();
    let weight = values(layer.weight.val());
    let bias = values(layer.bias.val());
    let fold = norm.map(|n| {
        let eps = n.norm.epsilon as f32;
        let (gamma, beta) = (values(n.norm.gamma.val()), values(n.norm.beta.val()));
        let (mean, var) = (values(n.norm.running_mean.value()), values(n.norm.running_var.value()));
        let scale: Vec<f32> = gamma.iter().zip(&var).map(|(g, v)| g / (v + eps).sqrt()).collect();
        (scale, beta, mean)
    });
    (0..k)
        .map(|m| {
            let mut w = weight[m * d_in * d_out..(m + 1) * d_in * d_out].to_vec();
            let mut b = bias[m * d_out..(m + 1) * d_out].to_vec();
            if let Some((scale, beta, mean)) = &fold {
                // Member m's features sit at m * d_out.. in the `[B, K * F]` view of the norm.
                let at = |f: usize| m * d_out + f;
                for row in w.chunks_mut(d_out) {
                    for (f, v) in row.iter_mut().enumerate() {
                        *v *= scale[at(f)];
                    }
                }
                for (f, v) in b.iter_mut().enumerate() {
                    *v = (*v - mean[at(f)]) * scale[at(f)] + beta[at(f)];
                }
            }
            FrozenLinear { d_input: d_in, d_output: d_out, weight: w, bias: b }
        })
        .collect()
}

/// The CVAE's decoder p(s_g | s, z), with its first layer split into the state rows and the
/// latent rows: sampling n subgoals for one state computes the state's part once.
#[derive(Debug, Clone)]
pub struct FrozenDecoder {
    pub mlp: FrozenMlp,
    pub state_size: usize,
    pub latent: usize,
}

impl FrozenDecoder {
    pub fn new(cvae: &SubgoalCvae) -> Self {
        let mlp = FrozenMlp::members(&cvae.decoder).swap_remove(0);
        let state_size = mlp.d_input() - cvae.latent;
        Self { mlp, state_size, latent: cvae.latent }
    }

    /// Subgoals for each state: `n = z rows / states` per state, in order.
    ///
    /// # Shapes
    /// - states: `[R, state]` (normalised)
    /// - z: `[R * n, latent]`
    /// - output: `[R * n, state]` (normalised)
    pub fn sample_with(&self, states: &[f32], z: &[f32]) -> Vec<f32> {
        let (d, l) = (self.state_size, self.latent);
        let r = states.len() / d;
        let n = z.len() / l / r.max(1);
        let first = &self.mlp.layers[0];
        let width = first.d_output;
        // Row i of W is input i: rows 0..d act on the state, rows d.. on z.
        let (w_state, w_latent) = first.weight.split_at(d * width);
        let mut state_part = first.bias.repeat(r);
        gemm_accumulate(r, d, width, states, w_state, &mut state_part);
        let mut hidden = Vec::with_capacity(r * n * width);
        for robot in 0..r {
            for _ in 0..n {
                hidden.extend_from_slice(&state_part[robot * width..(robot + 1) * width]);
            }
        }
        gemm_accumulate(r * n, l, width, z, w_latent, &mut hidden);
        if self.mlp.layers.len() == 1 {
            return hidden;
        }
        leaky_relu(&mut hidden);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        self.mlp.forward_from(1, &hidden, r * n, &mut a, &mut b);
        a
    }
}

/// The skill ensemble's members, for closed-loop inference.
#[derive(Debug, Clone)]
pub struct FrozenSkills {
    pub members: Vec<FrozenSkill>,
    pub hidden: usize,
    pub continuous_actions: usize,
    /// `GRIPPER_CLASSES`, or 0 for an action without a gripper.
    pub gripper_classes: usize,
}

#[derive(Debug, Clone)]
pub struct FrozenSkill {
    pub state_mlp: FrozenMlp,
    pub goal_mlp: FrozenMlp,
    /// `[2 * width, 4 * hidden]` with the LSTM bias.
    pub lstm_input: FrozenLinear,
    /// `[hidden, 4 * hidden]`
    pub lstm_recurrent: Vec<f32>,
    pub output_mlp: FrozenMlp,
}

/// Each member's first `steps` actions for R (state, goal) pairs.
#[derive(Debug, Clone)]
pub struct FrozenPlans {
    /// `[K, R, steps, continuous]`, normalised.
    pub continuous: Vec<f32>,
    /// `[K, R, steps]`, probability of the close class; empty without a gripper.
    pub close_probability: Vec<f32>,
}

impl FrozenSkills {
    pub fn new(skills: &SkillEnsemble) -> Self {
        let (state, goal, output) = (FrozenMlp::members(&skills.state_mlp), FrozenMlp::members(&skills.goal_mlp), FrozenMlp::members(&skills.output_mlp));
        let [k, d_in, gates] = skills.lstm_input.dims();
        let (input, recurrent, bias) = (values(skills.lstm_input.val()), values(skills.lstm_recurrent.val()), values(skills.lstm_bias.val()));
        let h = skills.hidden;
        let members = (0..k)
            .map(|m| FrozenSkill {
                state_mlp: state[m].clone(),
                goal_mlp: goal[m].clone(),
                lstm_input: FrozenLinear {
                    d_input: d_in,
                    d_output: gates,
                    weight: input[m * d_in * gates..(m + 1) * d_in * gates].to_vec(),
                    bias: bias[m * gates..(m + 1) * gates].to_vec(),
                },
                lstm_recurrent: recurrent[m * h * gates..(m + 1) * h * gates].to_vec(),
                output_mlp: output[m].clone(),
            })
            .collect();
        Self { members, hidden: h, continuous_actions: skills.continuous_actions, gripper_classes: skills.gripper_classes }
    }

    /// The same computation as `SkillEnsemble::forward_steps`, member by member.
    ///
    /// # Shapes
    /// - states, goals: `[R, state]` (normalised), shared by all members
    /// - output: see `FrozenPlans`
    pub fn forward_steps(&self, states: &[f32], goals: &[f32], steps: usize) -> FrozenPlans {
        use rayon::prelude::*;
        // Members are independent and, for a few robots, bound by reading their weights: one
        // core each.
        let per_member: Vec<(Vec<f32>, Vec<f32>)> = self.members.par_iter().map(|m| self.member_steps(m, states, goals, steps)).collect();
        let mut plans = FrozenPlans { continuous: vec![], close_probability: vec![] };
        for (continuous, close) in per_member {
            plans.continuous.extend(continuous);
            plans.close_probability.extend(close);
        }
        plans
    }

    /// One member's `[R, steps, continuous]` actions and `[R, steps]` close probabilities.
    fn member_steps(&self, member: &FrozenSkill, states: &[f32], goals: &[f32], steps: usize) -> (Vec<f32>, Vec<f32>) {
        let (h, c) = (self.hidden, self.continuous_actions);
        let r = states.len() / member.state_mlp.d_input();
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        let es = member.state_mlp.forward(states, r);
        let eg = member.goal_mlp.forward(goals, r);
        let w = member.state_mlp.d_output();
        let mut embedded = Vec::with_capacity(r * 2 * w);
        for row in 0..r {
            embedded.extend_from_slice(&es[row * w..(row + 1) * w]);
            embedded.extend_from_slice(&eg[row * w..(row + 1) * w]);
        }
        let mut projected = Vec::new();
        member.lstm_input.forward(&embedded, r, &mut projected);
        let (mut hidden, mut cell) = (vec![0f32; r * h], vec![0f32; r * h]);
        // Rows ordered (robot, step), as the burn module stacks them.
        let mut hidden_states = vec![0f32; r * steps * h];
        let mut gates = Vec::new();
        for step in 0..steps {
            gates.clear();
            gates.extend_from_slice(&projected);
            if step > 0 {
                gemm_accumulate(r, h, 4 * h, &hidden, &member.lstm_recurrent, &mut gates);
            }
            for row in 0..r {
                let g = &gates[row * 4 * h..(row + 1) * 4 * h];
                for j in 0..h {
                    let (i, f, cand, o) = (sigmoid(g[j]), sigmoid(g[h + j]), 2.0 * sigmoid(g[2 * h + j]) - 1.0, sigmoid(g[3 * h + j]));
                    let cj = f * cell[row * h + j] + i * cand;
                    cell[row * h + j] = cj;
                    hidden[row * h + j] = o * cj.tanh();
                }
                hidden_states[(row * steps + step) * h..(row * steps + step + 1) * h].copy_from_slice(&hidden[row * h..(row + 1) * h]);
            }
        }
        let out = member.output_mlp.forward(&hidden_states, r * steps);
        let mut continuous = Vec::with_capacity(r * steps * c);
        let mut close = Vec::with_capacity(r * steps);
        for row in out.chunks(c + self.gripper_classes) {
            continuous.extend_from_slice(&row[..c]);
            if self.gripper_classes == GRIPPER_CLASSES {
                // softmax over (open, close), class 1.
                close.push(sigmoid(row[c + 1] - row[c]));
            }
        }
        (continuous, close)
    }
}

#[cfg(test)]
mod tests {
    use burn::module::{Param, RunningState};
    use burn::tensor::Distribution;

    use super::*;
    use crate::model::{SkillEnsembleConfig, SubgoalCvaeConfig};

    /// Batch norms with statistics far from the identity, so that folding them is exercised.
    fn perturb(mlp: &mut EnsembleMlp, device: &Device) {
        for n in &mut mlp.norms {
            let f = n.members * n.features;
            let random = |lo: f64, hi: f64| Tensor::<1>::random([f], Distribution::Uniform(lo, hi), device);
            n.norm.gamma = Param::from_tensor(random(0.5, 2.0));
            n.norm.beta = Param::from_tensor(random(-0.5, 0.5));
            n.norm.running_mean = RunningState::new(random(-1.0, 1.0));
            n.norm.running_var = RunningState::new(random(0.2, 3.0));
        }
    }

    fn assert_close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0f32, f32::max);
        assert!(worst < 1e-5, "frozen and burn outputs differ by up to {worst:e}");
    }

    #[test]
    fn the_frozen_decoder_matches_the_burn_module() {
        let device = Device::default();
        let mut cvae = SubgoalCvaeConfig::new(11).with_latent(16).with_width(32).init(&device);
        perturb(&mut cvae.decoder, &device);
        let (r, n) = (3, 5);
        let states = Tensor::<2>::random([r, 11], Distribution::Normal(0.0, 1.0), &device);
        let z = Tensor::<2>::random([r * n, 16], Distribution::Normal(0.0, 1.0), &device);
        let expected = values(cvae.sample_with(states.clone(), z.clone()));
        assert_close(&FrozenDecoder::new(&cvae).sample_with(&values(states), &values(z)), &expected);
    }

    #[test]
    fn the_frozen_skills_match_the_burn_ensemble() {
        frozen_skills_match(SkillEnsembleConfig::new(9, 3, 4).with_members(3).with_mlp_width(24).with_lstm_hidden(20), 2);
    }

    #[test]
    fn the_frozen_skills_match_the_burn_ensemble_without_a_gripper() {
        frozen_skills_match(SkillEnsembleConfig::new(9, 2, 4).with_members(3).with_mlp_width(24).with_lstm_hidden(20).with_gripper(false), 2);
    }

    #[test]
    fn the_frozen_skills_match_the_burn_ensemble_at_the_paper_sizes() {
        // K = 5, 256 units, 16 rows: the sizes at which the fused LSTM's products take their
        // blocked paths (several 8-row and 32-column blocks, the packed recurrent weights).
        frozen_skills_match(SkillEnsembleConfig::new(9, 3, 7).with_members(5), 16);
    }

    fn frozen_skills_match(config: SkillEnsembleConfig, r: usize) {
        let device = Device::default();
        let mut skills = config.init(&device);
        for mlp in [&mut skills.state_mlp, &mut skills.goal_mlp, &mut skills.output_mlp] {
            perturb(mlp, &device);
        }
        let states = Tensor::<2>::random([r, 9], Distribution::Normal(0.0, 1.0), &device);
        let goals = Tensor::<2>::random([r, 9], Distribution::Normal(0.0, 1.0), &device);
        for steps in [1, skills.horizon] {
            let plan = skills.forward_steps(states.clone().unsqueeze_dim(0), goals.clone().unsqueeze_dim(0), steps);
            let close = plan.gripper_logits.map_or(vec![], |logits| values(burn::tensor::activation::softmax(logits, 3).narrow(3, 1, 1)));
            let frozen = FrozenSkills::new(&skills).forward_steps(&values(states.clone()), &values(goals.clone()), steps);
            assert_close(&frozen.continuous, &values(plan.continuous));
            assert_close(&frozen.close_probability, &close);
        }
    }
}
