//! One layer of an ensemble MLP (the K members' linear maps, then batch norm with the batch's
//! statistics and LeakyReLU, both optional) as one operation with a hand-written backward pass.
//!
//! Composed from burn ops a layer is a batched product, a bias add, batch norm (which views
//! `[K, B, F]` as `[B, K F]`: a transpose each way, reductions, a scale and a shift) and the
//! activation, each a pass over memory with its own backward node. At the ensembles' batch
//! sizes those passes cost more than the products. Here the forward pass is one product per
//! member and one pass over its rows; the backward pass, two passes and two products, with the
//! members spread over the cores. Training only (autodiff over `flex`, batch norm in training
//! mode): the caller composes burn ops everywhere else (`EnsembleMlp::forward_composed`, which
//! is also the reference this op is tested against).

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use rayon::prelude::*;

use super::host_ops::{contiguous, flex, slice};
use super::small_matmul::matmul;

/// Batch norm's affine parameters (`[K * F]`, member-major as `EnsembleBatchNorm` lays them
/// out) and epsilon.
pub struct Norm {
    pub gamma: Tensor<1>,
    pub beta: Tensor<1>,
    pub epsilon: f64,
}

/// The layer's output and, with batch norm, the batch's mean and biased variance per
/// (member, feature), `[K * F]` each, for the running statistics.
pub struct LayerOutput {
    pub output: Tensor<3>,
    pub batch_stats: Option<(Vec<f32>, Vec<f32>)>,
}

/// Whether the fused layer runs on this input: autodiff over flex.
pub fn applies(x: &Tensor<3>) -> bool {
    x.clone().try_into_primitive::<Autodiff<Flex>>().is_ok()
}

/// `leaky(norm(x W + b))`, each stage optional.
///
/// # Shapes
/// - x: `[K, batch, d_in]`, or `[1, batch, d_in]` to feed every member the same input
/// - weight: `[K, d_in, d_out]`
/// - bias: `[K, 1, d_out]`
/// - norm: gamma and beta `[K * d_out]`
/// - output: `[K, batch, d_out]`
///
/// # Panics
/// If `applies(&x)` is false, or on mismatched shapes.
pub fn forward(x: Tensor<3>, weight: Tensor<3>, bias: Tensor<3>, norm: Option<Norm>, slope: Option<f32>) -> LayerOutput {
    // Each operand's primitive and its node in the autodiff graph.
    let parts = |t: Tensor<3>| t.try_into_primitive::<Autodiff<Flex>>().expect("the fused layer runs on autodiff flex").into_parts();
    let ((x, gx), (w, gw), (b, gb)) = (parts(x), parts(weight), parts(bias));
    let [x, w, b] = [x, w, b].map(contiguous);
    let dims = Dims::of(&x, &w, &b);
    let (affine, affine_nodes) = match norm {
        Some(n) => {
            let one = |t: Tensor<1>| t.try_into_primitive::<Autodiff<Flex>>().expect("batch norm on autodiff flex").into_parts();
            let ((gamma, gg), (beta, gbeta)) = (one(n.gamma), one(n.beta));
            (Some((contiguous(gamma), contiguous(beta), n.epsilon as f32)), Some((gg, gbeta)))
        }
        None => (None, None),
    };
    assert!(affine.as_ref().is_none_or(|(g, _, _)| slice(g).len() == dims.members * dims.d_out), "batch norm over [K * d_out] features");
    let gamma = affine.as_ref().map(|(g, _, _)| g.clone());
    let members: Vec<MemberForward> = (0..dims.members)
        .into_par_iter()
        .map(|m| member_forward(&dims, m, slice(&x), slice(&w), slice(&b), affine.as_ref().map(|(g, beta, epsilon)| (slice(g), slice(beta), *epsilon)), slope))
        .collect();
    let joined = |part: fn(&MemberForward) -> &[f32]| concat(members.iter().map(part));
    let out = joined(|f| &f.out);
    let stats = affine.is_some().then(|| (joined(|f| &f.mean), joined(|f| &f.var)));
    let saved = Saved { dims, slope, x, w, gamma, normalized: joined(|f| &f.normalized), inv_std: joined(|f| &f.inv_std), activated: joined(|f| &f.activated) };
    drop(members);
    let out = flex(out, [dims.members, dims.batch, dims.d_out]);
    let output = match affine_nodes {
        Some((gg, gbeta)) => match LayerWithNorm.prepare::<NoCheckpointing>([gx, gw, gb, gg, gbeta]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(Arc::new(saved), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        },
        None => match Layer.prepare::<NoCheckpointing>([gx, gw, gb]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish(Arc::new(saved), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        },
    };
    LayerOutput { output: Tensor::from_primitive::<Autodiff<Flex>>(output), batch_stats: stats }
}

/// Sizes of one layer.
#[derive(Debug, Clone, Copy)]
struct Dims {
    members: usize,
    /// 1 when every member reads the same input.
    input_members: usize,
    batch: usize,
    d_in: usize,
    d_out: usize,
}

impl Dims {
    fn of(x: &FlexTensor, w: &FlexTensor, b: &FlexTensor) -> Self {
        let [x, w, b] = [x, w, b].map(|t| t.layout().shape().clone());
        let (members, d_in, d_out) = (w[0], w[1], w[2]);
        assert!(x[0] == members || x[0] == 1, "layer input [K or 1, batch, d_in], got {x:?} for K = {members}");
        assert_eq!(x[2], d_in, "layer input width");
        assert_eq!((b[0], b[1], b[2]), (members, 1, d_out), "layer bias [K, 1, d_out]");
        Self { members, input_members: x[0], batch: x[1], d_in, d_out }
    }

    fn input_of<'a>(&self, x: &'a [f32], member: usize) -> &'a [f32] {
        let n = self.batch * self.d_in;
        let m = if self.input_members == 1 { 0 } else { member };
        &x[m * n..(m + 1) * n]
    }
}

/// The members' buffers end to end.
fn concat<'a>(parts: impl Iterator<Item = &'a [f32]> + Clone) -> Vec<f32> {
    let mut all = Vec::with_capacity(parts.clone().map(<[f32]>::len).sum());
    parts.for_each(|p| all.extend_from_slice(p));
    all
}

/// `acc += row`, elementwise.
fn add_into(acc: &mut [f32], row: &[f32]) {
    acc.iter_mut().zip(row).for_each(|(a, v)| *a += v);
}

/// What the backward pass reads.
#[derive(Debug)]
struct Saved {
    dims: Dims,
    slope: Option<f32>,
    x: FlexTensor,
    w: FlexTensor,
    gamma: Option<FlexTensor>,
    /// With batch norm: `(y - mean) / std`, `[K, batch, d_out]`.
    normalized: Vec<f32>,
    /// With batch norm: `1 / sqrt(var + epsilon)`, `[K * d_out]`.
    inv_std: Vec<f32>,
    /// With the activation: its input, `[K, batch, d_out]` (only the sign is read).
    activated: Vec<f32>,
}

/// One member's forward pass: its output rows and what its backward pass reads (empty where a
/// stage is off).
#[derive(Default)]
struct MemberForward {
    out: Vec<f32>,
    normalized: Vec<f32>,
    inv_std: Vec<f32>,
    activated: Vec<f32>,
    mean: Vec<f32>,
    var: Vec<f32>,
}

fn member_forward(d: &Dims, m: usize, x: &[f32], w: &[f32], b: &[f32], norm: Option<(&[f32], &[f32], f32)>, slope: Option<f32>) -> MemberForward {
    let (rows, i, o) = (d.batch, d.d_in, d.d_out);
    let w = &w[m * i * o..(m + 1) * i * o];
    let b = &b[m * o..(m + 1) * o];
    let mut y = b.repeat(rows);
    matmul(rows, i, o, d.input_of(x, m), (i, 1), w, (o, 1), &mut y, o, true);
    let mut f = MemberForward::default();
    if let Some((gamma, beta, epsilon)) = norm {
        let (gamma, beta) = (&gamma[m * o..(m + 1) * o], &beta[m * o..(m + 1) * o]);
        let n = rows as f32;
        let mut mean = vec![0f32; o];
        y.chunks_exact(o).for_each(|row| add_into(&mut mean, row));
        mean.iter_mut().for_each(|v| *v /= n);
        let mut var = vec![0f32; o];
        for row in y.chunks_exact(o) {
            var.iter_mut().zip(row).zip(&mean).for_each(|((acc, v), mu)| *acc += (v - mu) * (v - mu));
        }
        var.iter_mut().for_each(|v| *v /= n);
        let inv_std: Vec<f32> = var.iter().map(|v| 1.0 / (v + epsilon).sqrt()).collect();
        let mut normalized = vec![0f32; rows * o];
        for (row, out) in normalized.chunks_exact_mut(o).zip(y.chunks_exact_mut(o)) {
            for ((((z, y), (mu, inv)), g), b) in row.iter_mut().zip(out.iter_mut()).zip(mean.iter().zip(&inv_std)).zip(gamma).zip(beta) {
                *z = (*y - mu) * inv;
                *y = *z * g + b;
            }
        }
        (f.normalized, f.inv_std, f.mean, f.var) = (normalized, inv_std, mean, var);
    }
    if let Some(slope) = slope {
        f.activated = y.clone();
        y.iter_mut().for_each(|v| *v *= if *v < 0.0 { slope } else { 1.0 });
    }
    f.out = y;
    f
}

/// One member's gradients: input (`[batch, d_in]`), weight, bias and, with batch norm, gamma and beta.
#[derive(Default)]
struct MemberGrads {
    x: Vec<f32>,
    w: Vec<f32>,
    b: Vec<f32>,
    gamma: Vec<f32>,
    beta: Vec<f32>,
}

fn member_backward(s: &Saved, m: usize, grad_out: &[f32]) -> MemberGrads {
    let d = s.dims;
    let (rows, i, o) = (d.batch, d.d_in, d.d_out);
    let span = m * rows * o..(m + 1) * rows * o;
    let mut g = grad_out[span.clone()].to_vec();
    if let Some(slope) = s.slope {
        g.iter_mut().zip(&s.activated[span.clone()]).for_each(|(g, z)| *g *= if *z < 0.0 { slope } else { 1.0 });
    }
    let mut grads = MemberGrads::default();
    if let Some(gamma) = &s.gamma {
        let gamma = &slice(gamma)[m * o..(m + 1) * o];
        let inv_std = &s.inv_std[m * o..(m + 1) * o];
        let normalized = &s.normalized[span];
        let (mut d_gamma, mut d_beta) = (vec![0f32; o], vec![0f32; o]);
        for (row, xhat) in g.chunks_exact(o).zip(normalized.chunks_exact(o)) {
            add_into(&mut d_beta, row);
            d_gamma.iter_mut().zip(row).zip(xhat).for_each(|((acc, g), z)| *acc += g * z);
        }
        // burn's batch-norm gradient: gamma / std * (g - mean(g) - xhat * mean(g xhat)).
        let n = rows as f32;
        let scale: Vec<f32> = gamma.iter().zip(inv_std).map(|(g, inv)| g * inv).collect();
        let (mean_g, mean_gz): (Vec<f32>, Vec<f32>) = d_beta.iter().zip(&d_gamma).map(|(b, gz)| (b / n, gz / n)).unzip();
        for (row, xhat) in g.chunks_exact_mut(o).zip(normalized.chunks_exact(o)) {
            for ((((g, z), scale), mg), mgz) in row.iter_mut().zip(xhat).zip(&scale).zip(&mean_g).zip(&mean_gz) {
                *g = scale * (*g - mg - z * mgz);
            }
        }
        (grads.gamma, grads.beta) = (d_gamma, d_beta);
    }
    let x = d.input_of(slice(&s.x), m);
    let w = &slice(&s.w)[m * i * o..(m + 1) * i * o];
    grads.b = vec![0f32; o];
    g.chunks_exact(o).for_each(|row| add_into(&mut grads.b, row));
    // The two products are independent: with five members on two cores, the core left idle by
    // the last member takes one (the same calls either way, so the same numbers).
    let (dw, dx) = rayon::join(
        || {
            let mut dw = vec![0f32; i * o];
            matmul(i, rows, o, x, (1, i), &g, (o, 1), &mut dw, o, false);
            dw
        },
        || {
            let mut dx = vec![0f32; rows * i];
            matmul(rows, o, i, &g, (o, 1), w, (1, o), &mut dx, i, false);
            dx
        },
    );
    (grads.w, grads.x) = (dw, dx);
    grads
}

/// Every member's gradients, and the input's: per member, or summed over members when they
/// read the same input.
fn backward_all(s: &Saved, grad_out: FlexTensor) -> (FlexTensor, FlexTensor, FlexTensor, Option<(FlexTensor, FlexTensor)>) {
    let d = s.dims;
    let (k, rows, i, o) = (d.members, d.batch, d.d_in, d.d_out);
    let grad_out = contiguous(grad_out);
    let grad_out = slice(&grad_out);
    let members: Vec<MemberGrads> = (0..k).into_par_iter().map(|m| member_backward(s, m, grad_out)).collect();
    let joined = |part: fn(&MemberGrads) -> &[f32]| concat(members.iter().map(part));
    let x = if d.input_members == 1 {
        let mut sum = vec![0f32; rows * i];
        members.iter().for_each(|g| add_into(&mut sum, &g.x));
        flex(sum, [1, rows, i])
    } else {
        flex(joined(|g| &g.x), [k, rows, i])
    };
    let w = flex(joined(|g| &g.w), [k, i, o]);
    let b = flex(joined(|g| &g.b), [k, 1, o]);
    let affine = s.gamma.is_some().then(|| (flex(joined(|g| &g.gamma), [k * o]), flex(joined(|g| &g.beta), [k * o])));
    (x, w, b, affine)
}

/// The layer without batch norm: parents input, weight, bias.
#[derive(Debug)]
struct Layer;

/// The layer with batch norm: parents input, weight, bias, gamma, beta.
#[derive(Debug)]
struct LayerWithNorm;

impl Backward<Flex, 3> for Layer {
    type State = Arc<Saved>;

    fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let (x, w, b, _) = backward_all(&ops.state, grads.consume::<Flex>(&ops.node));
        for (parent, grad) in ops.parents.into_iter().zip([x, w, b]) {
            if let Some(node) = parent {
                grads.register::<Flex>(node.id, grad);
            }
        }
    }
}

impl Backward<Flex, 5> for LayerWithNorm {
    type State = Arc<Saved>;

    fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let (x, w, b, affine) = backward_all(&ops.state, grads.consume::<Flex>(&ops.node));
        let (gamma, beta) = affine.expect("batch-norm gradients");
        for (parent, grad) in ops.parents.into_iter().zip([x, w, b, gamma, beta]) {
            if let Some(node) = parent {
                grads.register::<Flex>(node.id, grad);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::module::Module;
    use burn::tensor::Distribution;

    use crate::model::{EnsembleMlp, EnsembleMlpConfig};

    use super::*;
    use crate::model::host_ops::tests::{assert_close_to_largest, values};


    /// Every parameter of the MLP with its gradient, the input's gradient, the output and the
    /// running statistics, from the fused layers or from burn ops.
    fn run(mlp: &EnsembleMlp, x: &Tensor<3>, weights: &Tensor<3>, fused: bool) -> Vec<(String, Vec<f32>)> {
        let x = x.clone().require_grad();
        assert!(applies(&x));
        let out = if fused { mlp.forward(x.clone()) } else { mlp.forward_composed(x.clone()) };
        // Weigh every output differently, so that a misplaced gradient shows.
        let loss = (out.clone() * weights.clone()).sum() + out.clone().powf_scalar(2.0).sum();
        let grads = loss.backward();
        let mut seen = vec![("output".to_string(), values(out)), ("input gradient".to_string(), values(x.grad(&grads).expect("input gradient")))];
        for (i, layer) in mlp.layers.iter().enumerate() {
            seen.push((format!("layer {i} weight gradient"), values(layer.weight.val().grad(&grads).expect("weight gradient"))));
            seen.push((format!("layer {i} bias gradient"), values(layer.bias.val().grad(&grads).expect("bias gradient"))));
        }
        for (i, n) in mlp.norms.iter().enumerate() {
            seen.push((format!("norm {i} gamma gradient"), values(n.norm.gamma.val().grad(&grads).expect("gamma gradient"))));
            seen.push((format!("norm {i} beta gradient"), values(n.norm.beta.val().grad(&grads).expect("beta gradient"))));
            seen.push((format!("norm {i} running mean"), values(n.norm.running_mean.value_sync())));
            seen.push((format!("norm {i} running var"), values(n.norm.running_var.value_sync())));
        }
        seen
    }

    fn fused_matches_composed(members: usize, input_members: usize, batch: usize, batch_norm: bool) {
        let device = Device::default().autodiff();
        let config = EnsembleMlpConfig::new(members, 7, 4).with_width(24).with_depth(3).with_batch_norm(batch_norm);
        let mlp = config.init(&device);
        // Two copies of the same weights, each with its own running statistics.
        let copy = || config.init(&device).load_record(mlp.clone().into_record());
        let x = Tensor::<3>::random([input_members, batch, 7], Distribution::Normal(0.5, 2.0), &device);
        let weights = Tensor::<3>::random([members, batch, 4], Distribution::Normal(0.0, 1.0), &device);
        let (fused, composed) = (run(&copy(), &x, &weights, true), run(&copy(), &x, &weights, false));
        // Measured against each quantity's largest element (see `assert_close_to_largest`).
        // Over 140 unseeded runs of each test the worst was 1.4e-5, a bias gradient before batch
        // norm (zero but for rounding); everything else stayed under 2e-6. A misplaced gradient
        // differs by order one.
        for ((what, f), (_, c)) in fused.iter().zip(&composed) {
            assert_close_to_largest(what, f, c, 1e-4);
        }
    }

    #[test]
    fn the_fused_layers_match_burns_with_batch_norm() {
        fused_matches_composed(3, 3, 16, true);
    }

    #[test]
    fn the_fused_layers_match_burns_with_a_shared_input() {
        fused_matches_composed(3, 1, 5, true);
    }

    #[test]
    fn the_fused_layers_match_burns_without_batch_norm() {
        fused_matches_composed(2, 2, 50, false);
    }
}
