//! Host-side helpers of the fused ops (`fused_lstm`, `fused_layer`): flex tensors as slices and
//! back. Their matrix products are in `small_matmul`.

use burn::backend::flex::FlexTensor;
use burn::prelude::*;

pub(crate) fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() { t } else { t.to_contiguous() }
}

pub(crate) fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().expect("a contiguous f32 tensor")
}

pub(crate) fn flex(data: Vec<f32>, shape: impl Into<burn::tensor::Shape>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape.into()))
}

/// What the fused ops' tests compare.
#[cfg(test)]
pub(crate) mod tests {
    use burn::prelude::*;

    pub(crate) fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_into_vec::<f32>().expect("f32")
    }

    /// `a` and `b` agree to `tolerance`, relative to 1 + |b|.
    pub(crate) fn assert_close(what: &str, a: &[f32], b: &[f32], tolerance: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0f32, f32::max);
        assert!(worst < tolerance, "{what}: fused and composed differ by up to {worst:e}");
    }

    /// `a` and `b` agree to `tolerance` of 1 + b's largest magnitude: the scale of f32 sums taken
    /// in another order, whose error follows their largest terms, not their result (a bias
    /// gradient before batch norm is zero up to that rounding).
    pub(crate) fn assert_close_to_largest(what: &str, a: &[f32], b: &[f32], tolerance: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = 1.0 + b.iter().fold(0f32, |m, v| m.max(v.abs()));
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / scale).fold(0f32, f32::max);
        assert!(worst < tolerance, "{what}: fused and composed differ by up to {worst:e} of the largest element");
    }
}
