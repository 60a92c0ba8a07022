//! The matrix products of training and inference: `c (+)= a b` on the calling thread, for the
//! shapes of a training step (a few to a few hundred rows: the batch, or batch times steps) and
//! of the gate (1024 sampled subgoals).
//!
//! **The same numbers on every machine.** Every element of a product is one chain of fused
//! multiply-adds over k, in order, from its starting value (zero, or c's own value when
//! accumulating): `c_ij = fma(a_i,k-1 b_k-1,j, ... fma(a_i0 b_0j, c_ij))`. Each fma rounds once,
//! so the result depends on the operands alone: not on the vector width, the blocking, the
//! number of threads or which kernel ran. Three kernels compute exactly that chain: AVX-512
//! (8 rows by 32 columns of accumulators), AVX2 with FMA (6 by 16, the 16 registers' worth),
//! and a portable one through `f32::mul_add` (a software fma where the CPU has none: slow, but
//! the same numbers). Libraries that block k by the cache sizes they detect, or reduce with
//! horizontal sums, give other roundings on other CPUs; measured: the same code and data
//! trained to other thresholds and another policy on two machines.
//!
//! A right operand that is a transpose (a weight in a backward pass) is not read down its
//! columns: either it is copied into rows once, or, when that copy is the larger, the product
//! is taken transposed, `c^T = b^T a^T`, with b^T's rows read as they lie. Both keep each
//! element's chain as above, since `x y = y x` exactly.
//!
//! Streaming the right operand's rows from cache into a block of accumulators is also what
//! makes these shapes fast: a general library packs both operands into tiles before every
//! call, which pays off for large square products but not at 16 rows (measured here: `gemm`
//! 12 GFLOP/s on the LSTM's 16 x 256 x 1024 recurrent product, `matrixmultiply` 42, this
//! kernel about 100; `pato-train bench train` prints the kernels side by side).

/// Which kernel computes the chains (all give the same numbers).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    Avx512,
    Avx2Fma,
    Portable,
}

impl Kernel {
    /// The fastest this CPU has.
    pub fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Self::Avx2Fma;
            }
        }
        Self::Portable
    }

    /// Whether this CPU can run it.
    pub fn available(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Self::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2Fma => std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma"),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx512 | Self::Avx2Fma => false,
            Self::Portable => true,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "AVX-512",
            Self::Avx2Fma => "AVX2+FMA",
            Self::Portable => "portable (f32::mul_add)",
        }
    }
}

/// The kernel of this process, detected once. `PATO_MATMUL_KERNEL` (`avx512`, `avx2` or
/// `portable`, a variable only tests set) chooses another, to show that each gives the same
/// numbers.
fn kernel() -> Kernel {
    static KERNEL: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
    *KERNEL.get_or_init(|| match std::env::var("PATO_MATMUL_KERNEL").as_deref() {
        Err(_) => Kernel::best(),
        Ok(name) => {
            let kernel = match name {
                "avx512" => Kernel::Avx512,
                "avx2" => Kernel::Avx2Fma,
                "portable" => Kernel::Portable,
                other => panic!("PATO_MATMUL_KERNEL={other}: the kernels are avx512, avx2 and portable"),
            };
            assert!(kernel.available(), "PATO_MATMUL_KERNEL={name}: this CPU cannot run the {} kernel", kernel.name());
            kernel
        }
    })
}

/// The kernel this process's products run on.
pub fn current_kernel() -> Kernel {
    kernel()
}

/// Where b's element (kk, j) is: `b + (j / 32) block_stride + kk row_stride + j % 32`. A
/// row-major b has blocks 32 apart; a packed one (`Packed`), rows 32 apart.
#[derive(Clone, Copy)]
struct Right {
    b: *const f32,
    block_stride: usize,
    row_stride: usize,
}

/// Columns per block of a right operand's layout (`Right`, `Packed`).
const PANEL: usize = 32;

/// `c[m, n] (+)= a[m, k] b[k, n]`; `a` and `b` with any (row, column) strides, `c` with rows
/// `c_row` apart.
///
/// # Panics
/// If an operand is too short for its shape and strides.
#[allow(clippy::too_many_arguments)]
pub(crate) fn matmul(m: usize, k: usize, n: usize, a: &[f32], a_strides: (usize, usize), b: &[f32], b_strides: (usize, usize), c: &mut [f32], c_row: usize, accumulate: bool) {
    matmul_with(kernel(), m, k, n, a, a_strides, b, b_strides, c, c_row, accumulate)
}

/// [`matmul`] by a given kernel (for the tests and the bench: every kernel, the same numbers).
///
/// # Panics
/// As `matmul`, and if this CPU cannot run `kernel`.
#[allow(clippy::too_many_arguments)]
pub fn matmul_with(kernel: Kernel, m: usize, k: usize, n: usize, a: &[f32], a_strides: (usize, usize), b: &[f32], b_strides: (usize, usize), c: &mut [f32], c_row: usize, accumulate: bool) {
    assert!(kernel.available(), "this CPU cannot run the {} kernel", kernel.name());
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
    if b_strides.1 == 1 {
        // SAFETY: the assert above bounds every element addressed with these strides.
        return unsafe { run(kernel, m, k, n, a.as_ptr(), a_strides, Right { b: b.as_ptr(), block_stride: PANEL, row_stride: b_strides.0 }, c.as_mut_ptr(), c_row, accumulate) };
    }
    // b's rows are not contiguous. Copying b into rows costs k n floats; taking the product
    // transposed, a's transpose (m k) and c's both ways (2 m n), while b^T is read in place as
    // the left operand (any strides).
    if m * k + 2 * m * n < k * n {
        let at = gather(k, m, a, (a_strides.1, a_strides.0));
        let mut ct = if accumulate { gather(n, m, c, (1, c_row)) } else { vec![0f32; n * m] };
        // SAFETY: b^T is [n, k] at strides (b_strides.1, b_strides.0), bounded by the assert
        // above; a^T and c^T are fresh [k, m] and [n, m] buffers.
        unsafe { run(kernel, n, k, m, b.as_ptr(), (b_strides.1, b_strides.0), Right { b: at.as_ptr(), block_stride: PANEL, row_stride: m }, ct.as_mut_ptr(), m, accumulate) };
        for (j, column) in ct.chunks_exact(m).enumerate() {
            for (i, v) in column.iter().enumerate() {
                c[i * c_row + j] = *v;
            }
        }
        return;
    }
    let b = gather(k, n, b, b_strides);
    // SAFETY: b is a fresh copy of k rows of n; a and c as asserted above.
    unsafe { run(kernel, m, k, n, a.as_ptr(), a_strides, Right { b: b.as_ptr(), block_stride: PANEL, row_stride: n }, c.as_mut_ptr(), c_row, accumulate) }
}

/// # Safety
/// The CPU must have `kernel`'s features, and every element addressed in bounds.
#[allow(clippy::too_many_arguments)]
unsafe fn run(kernel: Kernel, m: usize, k: usize, n: usize, a: *const f32, a_strides: (usize, usize), b: Right, c: *mut f32, ldc: usize, accumulate: bool) {
    // SAFETY: forwarded.
    unsafe {
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => avx512::matmul(m, k, n, a, a_strides, b, c, ldc, accumulate),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => avx2::matmul(m, k, n, a, a_strides, b, c, ldc, accumulate),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx512 | Kernel::Avx2Fma => unreachable!("checked by `available`"),
            Kernel::Portable => portable(m, k, n, a, a_strides, b, c, ldc, accumulate),
        }
    }
}

/// The chains one element at a time.
///
/// # Safety
/// Every element addressed in bounds.
#[allow(clippy::too_many_arguments)]
unsafe fn portable(m: usize, k: usize, n: usize, a: *const f32, (a_row, a_col): (usize, usize), b: Right, c: *mut f32, ldc: usize, accumulate: bool) {
    for i in 0..m {
        for j in 0..n {
            // SAFETY: i < m, j < n, kk < k, as the caller bounds.
            unsafe {
                let at = c.add(i * ldc + j);
                let mut acc = if accumulate { *at } else { 0.0 };
                let column = b.b.add((j / PANEL) * b.block_stride + j % PANEL);
                for kk in 0..k {
                    acc = (*a.add(i * a_row + kk * a_col)).mul_add(*column.add(kk * b.row_stride), acc);
                }
                *at = acc;
            }
        }
    }
}

/// A right operand reused over many products (the LSTM's recurrent weights, or their
/// transpose in the backward pass, over the steps of an unroll), laid out once: each block of 32
/// columns is one contiguous run, and a transpose is made once instead of at every step.
pub(crate) struct Packed {
    k: usize,
    n: usize,
    /// `[n / 32 rounded up][k][32]`, zero-padded.
    data: Vec<f32>,
}

impl Packed {
    /// b `[k, n]` at `strides`.
    pub(crate) fn new(k: usize, n: usize, b: &[f32], (row_stride, col_stride): (usize, usize)) -> Self {
        let blocks = n.div_ceil(PANEL);
        let mut data = vec![0f32; blocks * k * PANEL];
        for (block, panel) in data.chunks_mut((k * PANEL).max(1)).enumerate() {
            let (start, width) = (block * PANEL, (n - block * PANEL).min(PANEL));
            if col_stride == 1 {
                for (kk, row) in panel.chunks_mut(PANEL).enumerate() {
                    row[..width].copy_from_slice(&b[kk * row_stride + start..kk * row_stride + start + width]);
                }
            } else {
                // Each of the block's columns is read whole (contiguous when b is a
                // transpose) and written down the panel's lane.
                for lane in 0..width {
                    let column = (start + lane) * col_stride;
                    for (v, out) in (0..k).map(|kk| b[column + kk * row_stride]).zip(panel[lane..].iter_mut().step_by(PANEL)) {
                        *out = v;
                    }
                }
            }
        }
        Self { k, n, data }
    }
}

/// `c[m, n] (+)= a[m, k] b[k, n]` with b packed; as `matmul` otherwise.
pub(crate) fn matmul_packed(m: usize, a: &[f32], a_strides: (usize, usize), b: &Packed, c: &mut [f32], c_row: usize, accumulate: bool) {
    let (k, n) = (b.k, b.n);
    if m == 0 || n == 0 || k == 0 {
        return matmul(m, k, n, a, a_strides, &b.data, (n.max(1), 1), c, c_row, accumulate);
    }
    let reach = |rows: usize, cols: usize, (rs, cs): (usize, usize)| (rows - 1) * rs + (cols - 1) * cs + 1;
    assert!(a.len() >= reach(m, k, a_strides) && c.len() >= reach(m, n, (c_row, 1)), "operand sizes");
    // SAFETY: the assert bounds a and c, and the panels hold k rows of 32 for every block of
    // columns; the kernel is this CPU's.
    unsafe { run(kernel(), m, k, n, a.as_ptr(), a_strides, Right { b: b.data.as_ptr(), block_stride: k * PANEL, row_stride: PANEL }, c.as_mut_ptr(), c_row, accumulate) };
}

/// The `rows x cols` matrix at `strides` in `x`, copied with contiguous rows (a transpose when
/// the strides are a row-major matrix's swapped).
pub(crate) fn gather(rows: usize, cols: usize, x: &[f32], (row_stride, col_stride): (usize, usize)) -> Vec<f32> {
    let mut out = vec![0f32; rows * cols];
    if col_stride == 1 {
        for (r, row) in out.chunks_mut(cols.max(1)).enumerate().take(rows) {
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

    use super::{PANEL, Right};

    /// Rows of a block: 8 rows by 2 vectors of 16 columns is 16 accumulators, leaving registers
    /// for the two vectors of b and the broadcast of a.
    const ROWS: usize = 8;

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
                let mut row = right.b.add((j / PANEL).wrapping_mul(right.block_stride));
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
            j += PANEL;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::{PANEL, Right};

    /// 6 rows by 2 vectors of 8 columns: 12 accumulators, two vectors of b and a broadcast of a
    /// in the 16 registers.
    const ROWS: usize = 6;
    const COLUMNS: usize = 16;

    /// `c (+)= a b`, c's rows contiguous.
    ///
    /// # Safety
    /// avx2 and fma must be available, and every addressed element in bounds.
    #[target_feature(enable = "avx2,fma")]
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

    /// The mask of the first `left` of 8 lanes, for `maskload` / `maskstore`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn lanes(left: usize) -> __m256i {
        let left = left.min(8) as i32;
        _mm256_cmpgt_epi32(_mm256_set1_epi32(left), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7))
    }

    /// R rows of `c (+)= a b`, 16 columns at a time (masked at the right edge).
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block<const R: usize>(k: usize, n: usize, a: *const f32, (a_row, a_col): (usize, usize), right: Right, c: *mut f32, ldc: usize, accumulate: bool) {
        let mut j = 0;
        while j < n {
            let left = n - j;
            let (low, high) = (lanes(left), lanes(left.saturating_sub(8)));
            // SAFETY (the whole block): masked lanes are neither read nor written; the others
            // are rows < R of c and a, columns < n of b and c, k < k of a and b.
            unsafe {
                let mut acc_low = [_mm256_setzero_ps(); R];
                let mut acc_high = [_mm256_setzero_ps(); R];
                if accumulate {
                    for r in 0..R {
                        let at = c.add(r * ldc + j);
                        acc_low[r] = _mm256_maskload_ps(at, low);
                        acc_high[r] = _mm256_maskload_ps(at.wrapping_add(8), high);
                    }
                }
                let a_rows: [*const f32; R] = std::array::from_fn(|r| a.wrapping_add(r.wrapping_mul(a_row)));
                // A 16-column block is one half of a 32-column panel.
                let mut row = right.b.wrapping_add((j / PANEL).wrapping_mul(right.block_stride) + j % PANEL);
                let mut column = 0usize;
                for _ in 0..k {
                    let (b_low, b_high) = (_mm256_maskload_ps(row, low), _mm256_maskload_ps(row.wrapping_add(8), high));
                    for r in 0..R {
                        let x = _mm256_set1_ps(*a_rows[r].add(column));
                        acc_low[r] = _mm256_fmadd_ps(x, b_low, acc_low[r]);
                        acc_high[r] = _mm256_fmadd_ps(x, b_high, acc_high[r]);
                    }
                    row = row.wrapping_add(right.row_stride);
                    column = column.wrapping_add(a_col);
                }
                for r in 0..R {
                    let at = c.add(r * ldc + j);
                    _mm256_maskstore_ps(at, low, acc_low[r]);
                    _mm256_maskstore_ps(at.wrapping_add(8), high, acc_high[r]);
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

    /// Each element's fma chain over k, one at a time: the definition every kernel follows.
    fn chains(m: usize, k: usize, n: usize, a: &[f32], (ar, ac): (usize, usize), b: &[f32], (br, bc): (usize, usize), start: Option<&[f32]>) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let init = start.map_or(0.0, |s| s[i * n + j]);
                c[i * n + j] = (0..k).fold(init, |acc, kk| a[i * ar + kk * ac].mul_add(b[kk * br + j * bc], acc));
            }
        }
        c
    }

    #[test]
    fn every_kernel_computes_each_elements_fma_chain_bit_for_bit() {
        let shapes = [(1, 1, 1), (7, 5, 15), (6, 3, 16), (9, 17, 17), (16, 33, 31), (13, 100, 37), (16, 64, 96), (9, 150, 21), (5, 259, 6), (16, 256, 256), (40, 128, 7)];
        let kernels: Vec<Kernel> = [Kernel::Avx512, Kernel::Avx2Fma, Kernel::Portable].into_iter().filter(|k| k.available()).collect();
        assert!(kernels.contains(&Kernel::Portable));
        for (m, k, n) in shapes {
            for (transpose_a, transpose_b) in [(false, false), (true, false), (false, true), (true, true)] {
                let (a, b) = (values(m * k, 1), values(k * n, 2));
                let a_strides = if transpose_a { (1, m) } else { (k, 1) };
                let b_strides = if transpose_b { (1, k) } else { (n, 1) };
                let start = values(m * n, 3);
                for accumulate in [false, true] {
                    let expected = chains(m, k, n, &a, a_strides, &b, b_strides, accumulate.then_some(&start[..]));
                    for &kernel in &kernels {
                        let mut c = start.clone();
                        matmul_with(kernel, m, k, n, &a, a_strides, &b, b_strides, &mut c, n, accumulate);
                        let same = c.iter().zip(&expected).all(|(x, y)| x.to_bits() == y.to_bits());
                        assert!(same, "{} kernel, {m}x{k}x{n}, transposed a {transpose_a} b {transpose_b}, accumulate {accumulate}: not the chains' bits", kernel.name());
                    }
                    let packed = Packed::new(k, n, &b, b_strides);
                    let mut c = start.clone();
                    matmul_packed(m, &a, a_strides, &packed, &mut c, n, accumulate);
                    assert!(c.iter().zip(&expected).all(|(x, y)| x.to_bits() == y.to_bits()), "packed, {m}x{k}x{n}");
                }
            }
        }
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
