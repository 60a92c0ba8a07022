//! The LSTM's activations over whole buffers: the logistic function and tanh, through an exp
//! written in plain arithmetic so that the compiler vectorises it (16 lanes with AVX-512).
//!
//! libm's `expf` is a call per element: at the ensembles' sizes (K x batch x 4 hidden gates
//! per step) those calls were half of the LSTM's forward pass. This exp has a relative error
//! under 3e-7 of libm's (2.3e-7 measured over
//! [-80, 80]), two f32 roundings.

/// exp(x) by range reduction, `x = n ln 2 + r` with |r| <= ln 2 / 2, and a degree-6
/// polynomial for exp(r) (Taylor coefficients, which at this |r| are within f32 rounding of
/// the minimax ones). Inputs beyond f32's range saturate to 0 and the largest finite values.
#[inline(always)]
fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that n ln 2 is exact in its high part.
    const LN2_HIGH: f32 = 0.693_359_4;
    const LN2_LOW: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding it rounds to an integer in the low mantissa bits, without a branch.
    const ROUND: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.0);
    let shifted = x * LOG2_E + ROUND;
    let n = shifted - ROUND;
    let r = x - n * LN2_HIGH - n * LN2_LOW;
    let p = 1.0 / 720.0;
    let p = p * r + 1.0 / 120.0;
    let p = p * r + 1.0 / 24.0;
    let p = p * r + 1.0 / 6.0;
    let p = p * r + 0.5;
    let p = p * r + 1.0;
    let p = p * r + 1.0;
    // 2^n from n's bits in the shifted sum.
    let exponent = (shifted.to_bits() as i32).wrapping_sub(ROUND.to_bits() as i32);
    // Wrapping: the dev profile checks overflow, and a check per lane stops vectorisation.
    p * f32::from_bits((exponent.wrapping_add(127) as u32) << 23)
}

#[inline(always)]
fn logistic(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[inline(always)]
fn tanh(x: f32) -> f32 {
    // tanh x = 2 logistic(2x) - 1: absolute error about 1e-7, which is what an LSTM's hidden
    // state (o tanh c, |o| < 1) sees.
    2.0 * logistic(2.0 * x) - 1.0
}

macro_rules! dispatch {
    ($(#[$doc:meta])* $name:ident, $avx512:ident, ($($arg:ident: $ty:ty),*), $body:block) => {
        $(#[$doc])*
        pub(crate) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: avx512f was detected.
                return unsafe { $avx512($($arg),*) };
            }
            $body
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        unsafe fn $avx512($($arg: $ty),*) $body
    };
}

dispatch!(
    /// `x = logistic(x)`, elementwise.
    logistic_in_place, logistic_in_place_avx512, (x: &mut [f32]), {
    x.iter_mut().for_each(|v| *v = logistic(*v));
});

dispatch!(
    /// `out = tanh(x)`, elementwise.
    tanh_into, tanh_into_avx512, (x: &[f32], out: &mut [f32]), {
    assert_eq!(x.len(), out.len(), "tanh: input and output lengths");
    out.iter_mut().zip(x).for_each(|(o, v)| *o = tanh(*v));
});

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<f32> {
        (-20_000..=20_000).map(|i| i as f32 * 1e-3).chain([-100.0, -87.5, 88.5, 100.0, 0.0, -0.0, 1e-8, -1e-8]).collect()
    }

    #[test]
    fn exp_is_within_f32_rounding_of_libm() {
        let worst = grid().into_iter().filter(|x| x.abs() <= 80.0).map(|x| ((exp(x) as f64 - (x as f64).exp()) / (x as f64).exp()).abs()).fold(0f64, f64::max);
        // Measured: 2.3e-7, two f32 roundings.
        assert!(worst < 3e-7, "exp is off by up to {worst:e} of libm's");
        assert!(exp(-200.0) < 1e-37, "saturates to about zero");
        assert!(exp(200.0).is_finite(), "saturates to a finite value");
    }

    #[test]
    fn the_activations_match_libm_on_the_slices() {
        let x = grid();
        let mut ours = x.clone();
        logistic_in_place(&mut ours);
        for (v, o) in x.iter().zip(&ours) {
            let libm = 1.0 / (1.0 + (-(*v as f64)).exp());
            assert!((*o as f64 - libm).abs() < 2e-7, "logistic({v}) = {o}, libm {libm}");
        }
        let mut t = vec![0f32; x.len()];
        tanh_into(&x, &mut t);
        for (v, o) in x.iter().zip(&t) {
            let libm = (*v as f64).tanh();
            assert!((*o as f64 - libm).abs() < 3e-7, "tanh({v}) = {o}, libm {libm}");
        }
    }
}
