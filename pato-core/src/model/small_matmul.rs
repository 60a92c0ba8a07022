//! The fused ops' matrix products: `c (+)= a b` on the calling thread, for the shapes of a
//! training step (a few to a few hundred rows: the batch, or batch times steps).
//!
//! A general matrix-multiply library packs both operands into tiles before every call, which
//! pays off for large square products. At 16 rows it does not: measured here, `gemm` reached
//! 12 GFLOP/s on the LSTM's 16 x 256 x 1024 recurrent product and `matrixmultiply` 42, while
//! streaming the right operand's rows straight from cache into an 8-row by 32-column block of
//! AVX-512 accumulators reaches about 100 (`pato-train bench train` prints the step's share of
//! the machine's peak). CPUs without AVX-512 go to `gemm`.

/// Below this depth a dot product's final horizontal sum costs more than copying b's
/// transpose (k n floats) for the row kernel: at the output layers' k = 5 the dot-product
/// kernel took a sixth of a skill-ensemble step.
const DOT_PRODUCT_DEPTH: usize = 128;

/// `c[m, n] (+)= a[m, k] b[k, n]`; `a` and `b` with any (row, column) strides, `c` with rows
/// `c_row` apart.
///
/// # Panics
/// If an operand is too short for its shape and strides.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(m: usize, k: usize, n: usize, a: &[f32], a_strides: (usize, usize), b: &[f32], b_strides: (usize, usize), c: &mut [f32], c_row: usize, accumulate: bool) {
    if m == 0 || n == 0 {
        return;
    }
    let reach = |rows: usize, cols: usize, (rs, cs): (usize, usize)| (rows - 1) * rs + (cols - 1) * cs + 1;
    assert!(a.len() >= reach(m, k.max(1), a_strides) && b.len() >= reach(k.max(1), n, b_strides) && c.len() >= reach(m, n, (c_row, 1)), "operand sizes");
    if k == 0 {
        if !accumulate {
            for r in 0..m {
                c[r * c_row..r * c_row + n].fill(0.0);
            }
        }
        return;
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY (all three): avx512f was detected; the assert above bounds every element
        // addressed with these strides, or the operand is a fresh copy of k rows of n.
        if b_strides.1 == 1 {
            unsafe { avx512::matmul(m, k, n, a.as_ptr(), a_strides, avx512::Right { b: b.as_ptr(), block_stride: 32, row_stride: b_strides.0 }, c.as_mut_ptr(), c_row, accumulate) };
        } else if b_strides.0 == 1 && a_strides.1 == 1 && k >= DOT_PRODUCT_DEPTH {
            // b is a row-major matrix's transpose (a weight's, in a backward pass): dot
            // products of a's rows with the matrix's rows, both contiguous.
            unsafe { avx512::matmul_transposed(m, k, n, a.as_ptr(), a_strides.0, b.as_ptr(), b_strides.1, c.as_mut_ptr(), c_row, accumulate) };
        } else {
            let b = gather(k, n, b, b_strides);
            unsafe { avx512::matmul(m, k, n, a.as_ptr(), a_strides, avx512::Right { b: b.as_ptr(), block_stride: 32, row_stride: n }, c.as_mut_ptr(), c_row, accumulate) };
        }
        return;
    }
    // SAFETY: as above. One thread: the fused ops already spread members over the cores.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            c_row as isize,
            accumulate,
            a.as_ptr(),
            a_strides.1 as isize,
            a_strides.0 as isize,
            b.as_ptr(),
            b_strides.1 as isize,
            b_strides.0 as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// A right operand reused over many products (the LSTM's recurrent weights, or their
/// transpose in the backward pass, over the steps of an unroll), laid out once: each block of 32
/// columns is one contiguous run, and a transpose is made once instead of at every step.
pub(crate) struct Packed {
    k: usize,
    n: usize,
    /// With AVX-512: `[n / 32 rounded up][k][32]`, zero-padded; otherwise `[k][n]`.
    data: Vec<f32>,
    panels: bool,
}

impl Packed {
    /// b `[k, n]` at `strides`.
    pub(crate) fn new(k: usize, n: usize, b: &[f32], (row_stride, col_stride): (usize, usize)) -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            let blocks = n.div_ceil(32);
            let mut data = vec![0f32; blocks * k * 32];
            for (block, panel) in data.chunks_mut(k * 32).enumerate() {
                let (start, width) = (block * 32, (n - block * 32).min(32));
                if col_stride == 1 {
                    for (kk, row) in panel.chunks_mut(32).enumerate() {
                        row[..width].copy_from_slice(&b[kk * row_stride + start..kk * row_stride + start + width]);
                    }
                } else {
                    // Each of the block's columns is read whole (contiguous when b is a
                    // transpose) and written down the panel's lane.
                    for lane in 0..width {
                        let column = (start + lane) * col_stride;
                        for (v, out) in (0..k).map(|kk| b[column + kk * row_stride]).zip(panel[lane..].iter_mut().step_by(32)) {
                            *out = v;
                        }
                    }
                }
            }
            return Self { k, n, data, panels: true };
        }
        Self { k, n, data: gather(k, n, b, (row_stride, col_stride)), panels: false }
    }
}

/// `c[m, n] (+)= a[m, k] b[k, n]` with b packed; as `matmul` otherwise.
pub(crate) fn matmul_packed(m: usize, a: &[f32], a_strides: (usize, usize), b: &Packed, c: &mut [f32], c_row: usize, accumulate: bool) {
    let (k, n) = (b.k, b.n);
    if !b.panels || m == 0 || n == 0 || k == 0 {
        return matmul(m, k, n, a, a_strides, &b.data, (n, 1), c, c_row, accumulate);
    }
    let reach = |rows: usize, cols: usize, (rs, cs): (usize, usize)| (rows - 1) * rs + (cols - 1) * cs + 1;
    assert!(a.len() >= reach(m, k, a_strides) && c.len() >= reach(m, n, (c_row, 1)), "operand sizes");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: panels exist only where avx512f was detected; the assert bounds a and c, and the
    // panels hold k rows of 32 for every block of columns.
    unsafe {
        avx512::matmul(m, k, n, a.as_ptr(), a_strides, avx512::Right { b: b.data.as_ptr(), block_stride: k * 32, row_stride: 32 }, c.as_mut_ptr(), c_row, accumulate)
    };
}

/// The `rows x cols` matrix at `strides` in `x`, copied with contiguous rows (a transpose when
/// the strides are a row-major matrix's swapped).
pub(crate) fn gather(rows: usize, cols: usize, x: &[f32], (row_stride, col_stride): (usize, usize)) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    if col_stride == 1 {
        for (r, row) in out.chunks_mut(cols).enumerate() {
            row.copy_from_slice(&x[r * row_stride..r * row_stride + cols]);
        }
        return out;
    }
    // Tiles of 16 x 16, so that the reads and the writes stay in cache lines already loaded.
    const TILE: usize = 16;
    for r0 in (0..rows).step_by(TILE) {
        let height = TILE.min(rows - r0);
        for c0 in (0..cols).step_by(TILE) {
            for c in c0..(c0 + TILE).min(cols) {
                let column = &mut out[r0 * cols + c..];
                for (r, v) in column.iter_mut().step_by(cols).take(height).enumerate() {
                    *v = x[(r0 + r) * row_stride + c * col_stride];
                }
            }
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// Rows of a block: 8 rows by 2 vectors of 16 columns is 16 accumulators, leaving registers
    /// for the two vectors of b and the broadcast of a.
    const ROWS: usize = 8;
    const COLUMNS: usize = 32;

    /// Where b's element (kk, j) is: `b + (j / 32) block_stride + kk row_stride + j % 32`. A
    /// row-major b has blocks 32 apart; a packed one (`Packed`), rows 32 apart.
    #[derive(Clone, Copy)]
    pub(super) struct Right {
        pub(super) b: *const f32,
        pub(super) block_stride: usize,
        pub(super) row_stride: usize,
    }

    /// `c (+)= a b`, c's rows contiguous.
    ///
    /// # Safety
    /// avx512f must be available, and every addressed element in bounds.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn matmul(m: usize, k: usize, n: usize, a: *const f32, a_strides: (usize, usize), b: Right, c: *mut f32, ldc: usize, accumulate: bool) {
        let mut r0 = 0;
        while r0 < m {
            let rows = (m - r0).min(ROWS);
            // SAFETY: forwarded; rows r0..r0 + rows are within m.
            unsafe {
                let a = a.add(r0 * a_strides.0);
                let c = c.add(r0 * ldc);
                match rows {
                    8 => block::<8>(k, n, a, a_strides, b, c, ldc, accumulate),
                    7 => block::<7>(k, n, a, a_strides, b, c, ldc, accumulate),
                    6 => block::<6>(k, n, a, a_strides, b, c, ldc, accumulate),
                    5 => block::<5>(k, n, a, a_strides, b, c, ldc, accumulate),
                    4 => block::<4>(k, n, a, a_strides, b, c, ldc, accumulate),
                    3 => block::<3>(k, n, a, a_strides, b, c, ldc, accumulate),
                    2 => block::<2>(k, n, a, a_strides, b, c, ldc, accumulate),
                    _ => block::<1>(k, n, a, a_strides, b, c, ldc, accumulate),
                }
            }
            r0 += rows;
        }
    }

    /// Rows of a and of b^T per block of `matmul_transposed`: 16 accumulators.
    const DOTS: usize = 4;

    /// `c (+)= a bt^T`: a `[m, k]` and bt `[n, k]` with contiguous rows, `lda` and `ldbt` apart.
    ///
    /// # Safety
    /// avx512f must be available, and every addressed element in bounds.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn matmul_transposed(m: usize, k: usize, n: usize, a: *const f32, lda: usize, bt: *const f32, ldbt: usize, c: *mut f32, ldc: usize, accumulate: bool) {
        for i0 in (0..m).step_by(DOTS) {
            for j0 in (0..n).step_by(DOTS) {
                // At the edges the missing rows repeat the last one and are not stored.
                let a_rows: [usize; DOTS] = std::array::from_fn(|r| (i0 + r).min(m - 1));
                let b_rows: [usize; DOTS] = std::array::from_fn(|r| (j0 + r).min(n - 1));
                // SAFETY: rows < m of a and < n of bt, columns < k (masked beyond).
                unsafe {
                    let mut acc = [[_mm512_setzero_ps(); DOTS]; DOTS];
                    let mut kk = 0;
                    while kk < k {
                        let mask = lanes(k - kk);
                        let x: [__m512; DOTS] = std::array::from_fn(|r| _mm512_maskz_loadu_ps(mask, a.add(a_rows[r] * lda + kk)));
                        let y: [__m512; DOTS] = std::array::from_fn(|r| _mm512_maskz_loadu_ps(mask, bt.add(b_rows[r] * ldbt + kk)));
                        for r in 0..DOTS {
                            for q in 0..DOTS {
                                acc[r][q] = _mm512_fmadd_ps(x[r], y[q], acc[r][q]);
                            }
                        }
                        kk += 16;
                    }
                    for r in 0..DOTS.min(m - i0) {
                        for q in 0..DOTS.min(n - j0) {
                            let at = c.add((i0 + r) * ldc + j0 + q);
                            *at = _mm512_reduce_add_ps(acc[r][q]) + if accumulate { *at } else { 0.0 };
                        }
                    }
                }
            }
        }
    }

    /// The first `left` of 16 lanes.
    #[inline]
    fn lanes(left: usize) -> __mmask16 {
        if left >= 16 { 0xffff } else { ((1u32 << left) - 1) as __mmask16 }
    }

    /// R rows of `c (+)= a b`, 32 columns at a time (masked at the right edge).
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const R: usize>(k: usize, n: usize, a: *const f32, (a_row, a_col): (usize, usize), right: Right, c: *mut f32, ldc: usize, accumulate: bool) {
        let mut j = 0;
        while j < n {
            let left = n - j;
            let (low, high) = (lanes(left), lanes(left.saturating_sub(16)));
            // SAFETY (the whole block): masked lanes are neither read nor written; the others
            // are rows < R of c and a, columns < n of b and c, k < k of a and b.
            unsafe {
                let mut acc_low = [_mm512_setzero_ps(); R];
                let mut acc_high = [_mm512_setzero_ps(); R];
                if accumulate {
                    for r in 0..R {
                        let at = c.add(r * ldc + j);
                        acc_low[r] = _mm512_maskz_loadu_ps(low, at);
                        acc_high[r] = _mm512_maskz_loadu_ps(high, at.add(16));
                    }
                }
                // Offsets computed outside the loop over k, with wrapping arithmetic: our crate
                // is built with overflow checks, and a check per element halves the rate.
                let a_rows: [*const f32; R] = std::array::from_fn(|r| a.wrapping_add(r.wrapping_mul(a_row)));
                let mut row = right.b.add((j / COLUMNS).wrapping_mul(right.block_stride));
                let mut column = 0usize;
                for _ in 0..k {
                    let (b_low, b_high) = (_mm512_maskz_loadu_ps(low, row), _mm512_maskz_loadu_ps(high, row.add(16)));
                    for r in 0..R {
                        let x = _mm512_set1_ps(*a_rows[r].add(column));
                        acc_low[r] = _mm512_fmadd_ps(x, b_low, acc_low[r]);
                        acc_high[r] = _mm512_fmadd_ps(x, b_high, acc_high[r]);
                    }
                    row = row.wrapping_add(right.row_stride);
                    column = column.wrapping_add(a_col);
                }
                for r in 0..R {
                    let at = c.add(r * ldc + j);
                    _mm512_mask_storeu_ps(at, low, acc_low[r]);
                    _mm512_mask_storeu_ps(at.add(16), high, acc_high[r]);
                }
            }
            j += COLUMNS;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The product by its definition, in f64.
    fn reference(m: usize, k: usize, n: usize, a: &[f32], (ar, ac): (usize, usize), b: &[f32], (br, bc): (usize, usize)) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|kk| a[i * ar + kk * ac] as f64 * b[kk * br + j * bc] as f64).sum::<f64>() as f32;
            }
        }
        c
    }

    fn values(len: usize, seed: usize) -> Vec<f32> {
        (0..len).map(|i| ((i * 7919 + seed * 104_729) % 2003) as f32 / 1001.0 - 1.0).collect()
    }

    #[test]
    fn products_match_their_definition_at_every_edge_and_stride() {
        // Row counts around the 8-row block, columns around the 16- and 32-lane edges, and
        // both layouts of each operand.
        for (m, k, n) in [(1, 1, 1), (7, 5, 15), (8, 3, 16), (9, 17, 17), (16, 33, 31), (13, 100, 37), (16, 64, 96), (9, 150, 21), (5, 259, 6)] {
            for (transpose_a, transpose_b) in [(false, false), (true, false), (false, true), (true, true)] {
                let (a, b) = (values(m * k, 1), values(k * n, 2));
                let a_strides = if transpose_a { (1, m) } else { (k, 1) };
                let b_strides = if transpose_b { (1, k) } else { (n, 1) };
                let expected = reference(m, k, n, &a, a_strides, &b, b_strides);
                let start = values(m * n, 3);
                let packed = Packed::new(k, n, &b, b_strides);
                for (accumulate, pack) in [(false, false), (true, false), (false, true), (true, true)] {
                    let mut c = start.clone();
                    if pack {
                        matmul_packed(m, &a, a_strides, &packed, &mut c, n, accumulate);
                    } else {
                        matmul(m, k, n, &a, a_strides, &b, b_strides, &mut c, n, accumulate);
                    }
                    let worst = c.iter().zip(&expected).zip(&start).map(|((got, e), s)| (got - if accumulate { e + s } else { *e }).abs()).fold(0f32, f32::max);
                    assert!(worst < 1e-4, "{m}x{k}x{n}, transposed a {transpose_a} b {transpose_b}, accumulate {accumulate}, packed {pack}: off by {worst:e}");
                }
            }
        }
    }
}
