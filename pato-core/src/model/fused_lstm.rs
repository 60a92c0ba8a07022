//! The K members' LSTM unrolled over a skill as one operation with a hand-written backward pass.
//!
//! Composed from burn's tensor ops, the unroll is about fifteen small kernels per step (a
//! product, the gate sigmoid, four narrows, the cell and hidden updates), each with its own
//! backward node: at batch 16 the step is bound by dispatch and allocation, not arithmetic.
//! Here the forward pass is one input projection per member, then per step one recurrent
//! product and one loop over the gates; the backward pass is one product per step (the
//! gradient of the hidden state) and three products at the end (the weight gradients and the
//! input's), with the members spread over the cores.
//!
//! The op runs on burn's `flex` backend (the default), with or without autodiff; on any other
//! backend the same arithmetic is composed from burn ops (`unroll_composed`), which is also
//! the reference the fused op is tested against.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::{Autodiff, Flex};
use burn::prelude::*;
use burn::tensor::activation::sigmoid;
use rayon::prelude::*;

use super::host_ops::{contiguous, flex, slice};
use super::small_matmul::{Packed, matmul, matmul_packed};
use super::vector_math::{logistic_in_place, tanh_into};

/// Hidden states of an LSTM started from zero state and fed the same input at every step.
///
/// Gates are ordered input, forget, cell, output; the cell candidate is `2 sigmoid(x) - 1`.
///
/// # Shapes
/// - embedded: `[K, batch, input]`
/// - input: `[K, input, 4 * hidden]`
/// - recurrent: `[K, hidden, 4 * hidden]`
/// - bias: `[K, 1, 4 * hidden]`
/// - output: `[K, batch, steps, hidden]`
pub fn unroll(embedded: Tensor<3>, input: Tensor<3>, recurrent: Tensor<3>, bias: Tensor<3>, steps: usize) -> Tensor<4> {
    if steps == 0 {
        let [k, b, _] = embedded.dims();
        let h = recurrent.dims()[1];
        return Tensor::zeros([k, b, 0, h], &embedded.device());
    }
    let operands = [embedded, input, recurrent, bias];
    if let Some(tracked) = autodiff_flex(&operands) {
        return unroll_tracked(tracked, steps);
    }
    if let Some(plain) = plain_flex(&operands) {
        let dims = Dims::of(&plain, steps);
        let (out, _) = forward(&dims, &plain, false);
        return Tensor::from_primitive::<Flex>(out);
    }
    let [embedded, input, recurrent, bias] = operands;
    unroll_composed(embedded, input, recurrent, bias, steps)
}

/// The same unroll composed from burn ops (any backend; burn derives its backward pass).
///
/// # Shapes
/// As in `unroll`.
pub fn unroll_composed(embedded: Tensor<3>, input: Tensor<3>, recurrent: Tensor<3>, bias: Tensor<3>, steps: usize) -> Tensor<4> {
    let [k, b, _] = embedded.dims();
    let h = recurrent.dims()[1];
    let projected = embedded.matmul(input) + bias;
    let mut hidden = Tensor::<3>::zeros([k, b, h], &projected.device());
    let mut cell = hidden.clone();
    let mut outputs = Vec::with_capacity(steps);
    for step in 0..steps {
        let gates = if step == 0 { projected.clone() } else { projected.clone() + hidden.matmul(recurrent.clone()) };
        let all = sigmoid(gates);
        let input = all.clone().narrow(2, 0, h);
        let forget = all.clone().narrow(2, h, h);
        let candidate = all.clone().narrow(2, 2 * h, h) * 2.0 - 1.0;
        let output = all.narrow(2, 3 * h, h);
        cell = forget * cell + input * candidate;
        hidden = output * cell.clone().tanh();
        outputs.push(hidden.clone());
    }
    Tensor::stack::<4>(outputs, 2)
}

/// The operands as flex primitives, if they are plain flex tensors.
fn plain_flex(operands: &[Tensor<3>; 4]) -> Option<[FlexTensor; 4]> {
    let mut out = Vec::with_capacity(4);
    for t in operands {
        out.push(contiguous(t.clone().try_into_primitive::<Flex>().ok()?));
    }
    out.try_into().ok()
}

type TrackedFlex = burn::backend::tensor::FloatTensor<Autodiff<Flex>>;

/// The operands as autodiff-over-flex primitives, if they are.
fn autodiff_flex(operands: &[Tensor<3>; 4]) -> Option<[TrackedFlex; 4]> {
    let mut out = Vec::with_capacity(4);
    for t in operands {
        out.push(t.clone().try_into_primitive::<Autodiff<Flex>>().ok()?);
    }
    out.try_into().ok()
}

/// Sizes of one unroll.
#[derive(Debug, Clone, Copy)]
struct Dims {
    members: usize,
    batch: usize,
    input: usize,
    hidden: usize,
    steps: usize,
}

impl Dims {
    fn of(operands: &[FlexTensor; 4], steps: usize) -> Self {
        let [e, w_in, w_rec, bias] = operands.each_ref().map(|t| t.layout().shape().clone());
        let (members, batch, input, hidden) = (e[0], e[1], e[2], w_rec[1]);
        assert_eq!((w_in[0], w_in[1], w_in[2]), (members, input, 4 * hidden), "LSTM input weights [K, input, 4 hidden]");
        assert_eq!((w_rec[0], w_rec[2]), (members, 4 * hidden), "LSTM recurrent weights [K, hidden, 4 hidden]");
        assert_eq!((bias[0], bias[1], bias[2]), (members, 1, 4 * hidden), "LSTM bias [K, 1, 4 hidden]");
        Self { members, batch, input, hidden, steps }
    }
}

/// What the backward pass reads, per member, concatenated over members.
#[derive(Debug)]
struct Saved {
    dims: Dims,
    /// The operands `[embedded, input, recurrent, bias]`.
    operands: [FlexTensor; 4],
    /// Gate activations (after the sigmoid), `[K, batch, steps, 4 * hidden]`.
    gates: Vec<f32>,
    /// Cell state entering each step, `[K, batch, steps, hidden]`.
    cell_in: Vec<f32>,
    /// `tanh` of the cell state leaving each step, `[K, batch, steps, hidden]`.
    cell_tanh: Vec<f32>,
    /// Hidden state entering each step (zero at step 0), `[K, batch, steps, hidden]`.
    hidden_in: Vec<f32>,
}

/// One member's slices of the saved state (see `Saved`).
struct SavedChunks<'a> {
    gates: &'a mut [f32],
    cell_in: &'a mut [f32],
    cell_tanh: &'a mut [f32],
    hidden_in: &'a mut [f32],
}

/// One member's unroll into `out` (`[batch, steps, hidden]`), keeping what the backward pass
/// needs in `save`.
fn member_forward(d: &Dims, member: usize, operands: &[FlexTensor; 4], out: &mut [f32], mut save: Option<SavedChunks<'_>>) {
    let (b, e, h, l) = (d.batch, d.input, d.hidden, d.steps);
    let g4 = 4 * h;
    let [x, w_in, w_rec, bias] = operands.each_ref().map(slice);
    let x = &x[member * b * e..(member + 1) * b * e];
    let w_in = &w_in[member * e * g4..(member + 1) * e * g4];
    let w_rec = &w_rec[member * h * g4..(member + 1) * h * g4];
    let bias = &bias[member * g4..(member + 1) * g4];
    // Constant over the unroll: computed once.
    let mut projected = bias.repeat(b);
    matmul(b, e, g4, x, (e, 1), w_in, (g4, 1), &mut projected, g4, true);
    let (mut hidden, mut cell) = (vec![0f32; b * h], vec![0f32; b * h]);
    let w_rec = Packed::new(h, g4, w_rec, (g4, 1));
    let mut pre = vec![0f32; b * g4];
    let mut cell_tanh = vec![0f32; h];
    for step in 0..l {
        pre.copy_from_slice(&projected);
        if step > 0 {
            matmul_packed(b, &hidden, (h, 1), &w_rec, &mut pre, g4, true);
        }
        logistic_in_place(&mut pre);
        for row in 0..b {
            let at = row * l + step;
            let (cell_row, hidden_row) = (&mut cell[row * h..(row + 1) * h], &mut hidden[row * h..(row + 1) * h]);
            if let Some(s) = save.as_mut() {
                s.cell_in[at * h..(at + 1) * h].copy_from_slice(cell_row);
                s.hidden_in[at * h..(at + 1) * h].copy_from_slice(hidden_row);
            }
            let p = &pre[row * g4..(row + 1) * g4];
            let (input, rest) = p.split_at(h);
            let (forget, rest) = rest.split_at(h);
            let (candidate, output) = rest.split_at(h);
            for (((c, i), f), s) in cell_row.iter_mut().zip(input).zip(forget).zip(candidate) {
                *c = f * *c + i * (2.0 * s - 1.0);
            }
            tanh_into(cell_row, &mut cell_tanh);
            let out_row = &mut out[at * h..(at + 1) * h];
            for (((hid, y), o), t) in hidden_row.iter_mut().zip(out_row.iter_mut()).zip(output).zip(&cell_tanh) {
                *hid = o * t;
                *y = o * t;
            }
            if let Some(s) = save.as_mut() {
                s.cell_tanh[at * h..(at + 1) * h].copy_from_slice(&cell_tanh);
                s.gates[at * g4..(at + 1) * g4].copy_from_slice(p);
            }
        }
    }
}

/// All members' unroll, `[K, batch, steps, hidden]`, and, if `save`, the backward state.
fn forward(d: &Dims, operands: &[FlexTensor; 4], save: bool) -> (FlexTensor, Option<(Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>)>) {
    let (rows, h) = (d.batch * d.steps, d.hidden);
    let mut out = vec![0f32; d.members * rows * h];
    if !save {
        out.par_chunks_mut(rows * h).enumerate().for_each(|(m, out)| member_forward(d, m, operands, out, None));
        return (flex(out, [d.members, d.batch, d.steps, h]), None);
    }
    let mut gates = vec![0f32; d.members * rows * 4 * h];
    let (mut cell_in, mut cell_tanh, mut hidden_in) = (vec![0f32; d.members * rows * h], vec![0f32; d.members * rows * h], vec![0f32; d.members * rows * h]);
    out.par_chunks_mut(rows * h)
        .zip(gates.par_chunks_mut(rows * 4 * h))
        .zip(cell_in.par_chunks_mut(rows * h))
        .zip(cell_tanh.par_chunks_mut(rows * h))
        .zip(hidden_in.par_chunks_mut(rows * h))
        .enumerate()
        .for_each(|(m, ((((out, gates), cell_in), cell_tanh), hidden_in))| member_forward(d, m, operands, out, Some(SavedChunks { gates, cell_in, cell_tanh, hidden_in })));
    (flex(out, [d.members, d.batch, d.steps, h]), Some((gates, cell_in, cell_tanh, hidden_in)))
}

fn unroll_tracked(tracked: [TrackedFlex; 4], steps: usize) -> Tensor<4> {
    let [e, w_in, w_rec, bias] = tracked;
    let (e, ge) = e.into_parts();
    let (w_in, gi) = w_in.into_parts();
    let (w_rec, gr) = w_rec.into_parts();
    let (bias, gb) = bias.into_parts();
    let operands = [contiguous(e), contiguous(w_in), contiguous(w_rec), contiguous(bias)];
    let dims = Dims::of(&operands, steps);
    let out = match FusedLstm.prepare::<NoCheckpointing>([ge, gi, gr, gb]).compute_bound().stateful() {
        OpsKind::Tracked(prep) => {
            let (out, saved) = forward(&dims, &operands, true);
            let (gates, cell_in, cell_tanh, hidden_in) = saved.expect("saved for backward");
            prep.finish(Arc::new(Saved { dims, operands, gates, cell_in, cell_tanh, hidden_in }), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(&dims, &operands, false).0),
    };
    Tensor::from_primitive::<Autodiff<Flex>>(out)
}

#[derive(Debug)]
struct FusedLstm;

/// One member's slices of the gradients: embedded, input weights, recurrent weights, bias.
struct MemberGrads<'a> {
    embedded: &'a mut [f32],
    input: &'a mut [f32],
    recurrent: &'a mut [f32],
    bias: &'a mut [f32],
}

fn member_backward(s: &Saved, member: usize, grad_out: &[f32], g: MemberGrads<'_>) {
    let d = &s.dims;
    let (b, e, h, l) = (d.batch, d.input, d.hidden, d.steps);
    let g4 = 4 * h;
    let [x, w_in, w_rec, _] = s.operands.each_ref().map(slice);
    let x = &x[member * b * e..(member + 1) * b * e];
    let w_in = &w_in[member * e * g4..(member + 1) * e * g4];
    let w_rec = &w_rec[member * h * g4..(member + 1) * h * g4];
    let rows = b * l;
    let gates = &s.gates[member * rows * g4..(member + 1) * rows * g4];
    let cell_in = &s.cell_in[member * rows * h..(member + 1) * rows * h];
    let cell_tanh = &s.cell_tanh[member * rows * h..(member + 1) * rows * h];
    let hidden_in = &s.hidden_in[member * rows * h..(member + 1) * rows * h];
    let grad_out = &grad_out[member * rows * h..(member + 1) * rows * h];

    // Gradient of the gates' pre-activations, rows (batch, step) like the saved buffers.
    let mut grad_pre = vec![0f32; rows * g4];
    let mut grad_projected = vec![0f32; b * g4];
    let (mut grad_hidden, mut grad_cell) = (vec![0f32; b * h], vec![0f32; b * h]);
    // W_rec^T laid out once for the product of every step.
    let w_rec_t = Packed::new(g4, h, w_rec, (1, g4));
    for step in (0..l).rev() {
        for row in 0..b {
            let at = row * l + step;
            let a = &gates[at * g4..(at + 1) * g4];
            let dy = &grad_out[at * h..(at + 1) * h];
            let (dh, dc) = (&mut grad_hidden[row * h..(row + 1) * h], &mut grad_cell[row * h..(row + 1) * h]);
            let dp = &mut grad_pre[at * g4..(at + 1) * g4];
            for j in 0..h {
                let (i, f, s_cand, o) = (a[j], a[h + j], a[2 * h + j], a[3 * h + j]);
                let t = cell_tanh[at * h + j];
                let dh_j = dh[j] + dy[j];
                let dc_j = dc[j] + dh_j * o * (1.0 - t * t);
                dp[j] = dc_j * (2.0 * s_cand - 1.0) * i * (1.0 - i);
                dp[h + j] = dc_j * cell_in[at * h + j] * f * (1.0 - f);
                dp[2 * h + j] = dc_j * i * 2.0 * s_cand * (1.0 - s_cand);
                dp[3 * h + j] = dh_j * t * o * (1.0 - o);
                dc[j] = dc_j * f;
            }
            for (acc, v) in grad_projected[row * g4..(row + 1) * g4].iter_mut().zip(dp.iter()) {
                *acc += v;
            }
        }
        if step > 0 {
            // dh_{step} = dG_step W_rec^T, the batch's rows of this step at stride L.
            let dp_step = &grad_pre[step * g4..];
            matmul_packed(b, dp_step, (l * g4, 1), &w_rec_t, &mut grad_hidden, h, false);
        }
    }
    // dX = dP W_in^T, dW_in = X^T dP, dW_rec = sum over (batch, step) of h_in^T dG (h_in = 0 at step 0).
    // Three independent products: with five members on two cores, the core left idle by the
    // last member takes some (the same calls either way, so the same numbers).
    let MemberGrads { embedded, input, recurrent, bias } = g;
    rayon::join(
        || matmul(h, rows, g4, hidden_in, (1, h), &grad_pre, (g4, 1), recurrent, g4, false),
        || {
            rayon::join(
                || matmul(b, g4, e, &grad_projected, (g4, 1), w_in, (1, g4), embedded, e, false),
                || matmul(e, b, g4, x, (1, e), &grad_projected, (g4, 1), input, g4, false),
            )
        },
    );
    bias.fill(0.0);
    for row in grad_projected.chunks(g4) {
        for (acc, v) in bias.iter_mut().zip(row) {
            *acc += v;
        }
    }
}

impl Backward<Flex, 4> for FusedLstm {
    type State = Arc<Saved>;

    fn backward(self, ops: Ops<Self::State, 4>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let saved = ops.state;
        let d = saved.dims;
        let grad_out = contiguous(grads.consume::<Flex>(&ops.node));
        let grad_out = slice(&grad_out);
        let (k, b, e, h, g4) = (d.members, d.batch, d.input, d.hidden, 4 * d.hidden);
        let (mut embedded, mut input, mut recurrent, mut bias) = (vec![0f32; k * b * e], vec![0f32; k * e * g4], vec![0f32; k * h * g4], vec![0f32; k * g4]);
        embedded
            .par_chunks_mut(b * e)
            .zip(input.par_chunks_mut(e * g4))
            .zip(recurrent.par_chunks_mut(h * g4))
            .zip(bias.par_chunks_mut(g4))
            .enumerate()
            .for_each(|(m, (((embedded, input), recurrent), bias))| member_backward(&saved, m, grad_out, MemberGrads { embedded, input, recurrent, bias }));
        let [pe, pi, pr, pb] = ops.parents;
        if let Some(node) = pe {
            grads.register::<Flex>(node.id, flex(embedded, [k, b, e]));
        }
        if let Some(node) = pi {
            grads.register::<Flex>(node.id, flex(input, [k, e, g4]));
        }
        if let Some(node) = pr {
            grads.register::<Flex>(node.id, flex(recurrent, [k, h, g4]));
        }
        if let Some(node) = pb {
            grads.register::<Flex>(node.id, flex(bias, [k, 1, g4]));
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::Distribution;

    use super::*;
    use crate::model::host_ops::tests::{assert_close, assert_close_to_largest, values};

    /// Random operands `[embedded, input, recurrent, bias]` for K = 3, batch 4, input 10, hidden 6.
    fn operands(device: &Device) -> [Tensor<3>; 4] {
        operands_of(device, 3, 4, 10, 6)
    }

    fn operands_of(device: &Device, k: usize, b: usize, e: usize, h: usize) -> [Tensor<3>; 4] {
        let r = |shape: [usize; 3], scale: f64| Tensor::<3>::random(shape, Distribution::Normal(0.0, scale), device);
        [r([k, b, e], 1.0), r([k, e, 4 * h], 0.4), r([k, h, 4 * h], 0.4), r([k, 1, 4 * h], 0.4)]
    }

    #[test]
    fn the_fused_forward_matches_the_composed_one() {
        let device = Device::default();
        let [x, wi, wr, bias] = operands(&device);
        assert!(plain_flex(&[x.clone(), wi.clone(), wr.clone(), bias.clone()]).is_some(), "the fused path runs on flex");
        for steps in [1, 5] {
            let fused = unroll(x.clone(), wi.clone(), wr.clone(), bias.clone(), steps);
            let composed = unroll_composed(x.clone(), wi.clone(), wr.clone(), bias.clone(), steps);
            assert_eq!(fused.dims(), composed.dims());
            assert_close("forward", &values(fused), &values(composed), 1e-5);
        }
    }

    #[test]
    fn the_fused_gradients_match_burns_own() {
        gradients_match(3, 4, 10, 6, 5);
    }

    #[test]
    fn the_fused_gradients_match_at_the_kitchen_horizon_and_batch() {
        // Wider than the tile of the products, 15 steps and batch 16 as in kitchen training.
        gradients_match(2, 16, 40, 36, 15);
    }

    fn gradients_match(k: usize, b: usize, e: usize, h: usize, steps: usize) {
        let device = Device::default().autodiff();
        let plain = operands_of(&Device::default(), k, b, e, h);
        // A loss that weighs every output differently, so that a misplaced gradient shows.
        let weights = Tensor::<4>::random([k, b, steps, h], Distribution::Normal(0.0, 1.0), &device);
        let grads_of = |fused: bool| {
            let [x, wi, wr, bias] = plain.clone().map(|t| Tensor::<3>::from_data(t.into_data(), &device).require_grad());
            assert!(autodiff_flex(&[x.clone(), wi.clone(), wr.clone(), bias.clone()]).is_some(), "the fused path runs on autodiff flex");
            let out = if fused {
                unroll(x.clone(), wi.clone(), wr.clone(), bias.clone(), steps)
            } else {
                unroll_composed(x.clone(), wi.clone(), wr.clone(), bias.clone(), steps)
            };
            let loss = (out.clone() * weights.clone()).sum() + out.powf_scalar(2.0).sum();
            let grads = loss.backward();
            [x, wi, wr, bias].map(|t| values(t.grad(&grads).expect("a gradient")))
        };
        let (fused, composed) = (grads_of(true), grads_of(false));
        // f32 sums in another order, through up to 15 steps of a saturated recurrence: an
        // element's error scales with the largest terms of its sums, not with its own value, so
        // it is measured against the gradient's largest element. Over 60 unseeded runs at the
        // kitchen shape the worst was 8.4e-6; a misplaced gradient differs by order one.
        for (name, (f, c)) in ["embedded", "input weights", "recurrent weights", "bias"].iter().zip(fused.iter().zip(&composed)) {
            assert_close_to_largest(name, f, c, 1e-4);
        }
    }
}
