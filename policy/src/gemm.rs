//! The one matrix-multiply entry point of every network (actors, `Act`, training).
//!
//! `C = alpha · op(A) · op(B) + beta · C` on row-major f32 buffers, where `op`
//! is the identity or a transpose. Transposes cost nothing: they are expressed
//! as strides to the `gemm` crate's kernels (the ones candle and faer build
//! on), single-threaded. On the learner's shapes they measured 1.0–1.7× the
//! speed of `matrixmultiply`'s AVX-512 kernels, and at or above faer's on all
//! but one shape (the 64-wide input gradient, within noise)
//! (`bench/gemm-kernels`, `docs/BENCHMARKS.md`).
//!
//! A thread may ask for bf16 operands ([`Precision::run`]): the learner does
//! for its update when configured to, and its products with at least
//! [`BF16_MIN_DIM`] rows, columns and inner dimension then go to
//! [`crate::gemm_bf16`] (f32 sums, f32 C). Everything else (every actor, every
//! policy query, the thin input and output layers) stays f32.
//!
//! # Layout
//! - [`Mat`] — a row-major matrix view with an optional transpose.
//! - [`Precision`] — f32 or bf16 operands, per thread.
//! - [`gemm`], [`gemm_then`] — the checked, safe wrapper around the raw
//!   kernels (counted by [`crate::gemm_accounting`] when that is on), the
//!   second with a layer's [`Epilogue`] (bias, ReLU) fused where the kernel can.
//! - [`kernel_family`] — which kernel runs on this CPU.

/// A row-major `rows × cols` matrix, used as itself or transposed.
#[derive(Debug, Clone, Copy)]
pub struct Mat<'a> {
    /// Row-major elements, `rows · cols` of them.
    pub data: &'a [f32],
    /// Rows as stored.
    pub rows: usize,
    /// Columns as stored.
    pub cols: usize,
    /// Use the transpose.
    pub transposed: bool,
}

impl<'a> Mat<'a> {
    /// The matrix as stored.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self { data, rows, cols, transposed: false }
    }

    /// Its transpose (no copy).
    pub fn t(self) -> Self {
        Self { transposed: !self.transposed, ..self }
    }

    /// (rows, columns) of op(M).
    pub(crate) fn op_shape(&self) -> (usize, usize) {
        (self.op_rows(), self.op_cols())
    }

    /// Element (i, j) of op(M).
    #[cfg(test)]
    pub(crate) fn at(&self, i: usize, j: usize) -> f32 {
        if self.transposed { self.data[j * self.cols + i] } else { self.data[i * self.cols + j] }
    }

    /// Rows of op(M).
    fn op_rows(&self) -> usize {
        if self.transposed { self.cols } else { self.rows }
    }

    /// Columns of op(M).
    fn op_cols(&self) -> usize {
        if self.transposed { self.rows } else { self.cols }
    }

    /// (row stride, column stride) of op(M) in elements.
    fn strides(&self) -> (isize, isize) {
        if self.transposed { (1, self.cols as isize) } else { (self.cols as isize, 1) }
    }
}

/// The operand precision of the calling thread's products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32 operands (every thread starts here).
    #[default]
    F32,
    /// bf16 operands, f32 sums, on CPUs where [`crate::gemm_bf16::available`].
    Bf16,
}

thread_local! {
    static PRECISION: std::cell::Cell<Precision> = const { std::cell::Cell::new(Precision::F32) };
}

/// Puts the thread's previous precision back when dropped (a panic included).
struct Restore(Precision);

impl Drop for Restore {
    fn drop(&mut self) {
        PRECISION.set(self.0);
    }
}

impl Precision {
    /// Runs `f` with this thread's products in this precision, then restores
    /// the one it had. bf16 on a CPU without AVX512-BF16 runs in f32.
    pub fn run<R>(self, f: impl FnOnce() -> R) -> R {
        let wanted = if self == Self::Bf16 && !crate::gemm_bf16::available() { Self::F32 } else { self };
        let _restore = Restore(PRECISION.replace(wanted));
        f()
    }

    /// The calling thread's precision.
    pub fn current() -> Self {
        PRECISION.get()
    }
}

impl std::fmt::Display for Precision {
    /// The learner config's name for it (`f32`, `bf16`).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        })
    }
}

/// bf16 only pays for its packing where every dimension is at least this
/// (`cargo bench -p stride-policy --bench gemm`: 1.6–1.7× f32 at 8192 × 256 ×
/// 256, no slower at 8192 × 64 × 64, slower at an inner dimension of 5).
pub const BF16_MIN_DIM: usize = 32;

/// Up to this many output rows skip the packing GEMM: for one observation (a
/// policy query) packing the weight matrix costs more than the product.
const SMALL_ROWS: usize = 4;

/// ... as long as the inner dimension is short: `small_rows` streams B once
/// per output row, so a few rows over thousands of k (the weight gradient of
/// a critic's action inputs, 4 × 8 192 · 8 192 × 64) go to the packing GEMM.
const SMALL_ROWS_MAX_INNER: usize = 1024;

/// `c = alpha · op(a) · op(b) + beta · c` for a few rows, as row-wise axpy over
/// the rows of `b` (contiguous, so the inner loop vectorises).
#[allow(clippy::too_many_arguments)]
fn small_rows(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32], m: usize, k: usize, n: usize) {
    let (rsa, csa) = a.strides();
    for i in 0..m {
        let out = &mut c[i * n..(i + 1) * n];
        if beta == 0.0 {
            out.iter_mut().for_each(|v| *v = 0.0);
        } else {
            out.iter_mut().for_each(|v| *v *= beta);
        }
        for p in 0..k {
            let x = alpha * a.data[i * rsa as usize + p * csa as usize];
            let row = &b.data[p * n..(p + 1) * n];
            for (o, &w) in out.iter_mut().zip(row) {
                *o += x * w;
            }
        }
    }
}

/// The kernel family [`gemm`] dispatches to on this CPU for the calling
/// thread's precision: bf16 → stride's AVX512-BF16 kernel; f32 → by the rule
/// of the `gemm` crate 0.19 (built with `x86-v4`), AVX-512F, else FMA, else
/// scalar (on x86-64; NEON on aarch64).
pub fn kernel_family() -> &'static str {
    if Precision::current() == Precision::Bf16 {
        return "stride AVX512-BF16 (bf16 operands, f32 sums)";
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "gemm 0.19 AVX-512F";
        }
        if std::arch::is_x86_feature_detected!("fma") {
            return "gemm 0.19 FMA (AVX2)";
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        if std::arch::is_aarch64_feature_detected!("neon") {
            return "gemm 0.19 NEON";
        }
    }
    "gemm 0.19 scalar"
}

/// What a layer does to a product's result before anyone reads it: add a bias
/// row, then ReLU. The bf16 kernel applies it as it writes each tile (no
/// second pass over C); the f32 path in one pass after the product.
#[derive(Debug, Clone, Copy, Default)]
pub struct Epilogue<'a> {
    /// Added to every row of C (`n` values).
    pub bias: Option<&'a [f32]>,
    /// `max(0, ·)` after the bias.
    pub relu: bool,
}

impl Epilogue<'_> {
    /// Applies it to the rows of `c` (`n` columns each).
    pub(crate) fn apply_rows(&self, c: &mut [f32], n: usize) {
        for row in c.chunks_exact_mut(n) {
            self.apply(row, 0);
        }
    }

    /// Applies it to `out`, the columns `j0 ..` of one row.
    #[inline(always)]
    pub(crate) fn apply(&self, out: &mut [f32], j0: usize) {
        match (self.bias, self.relu) {
            (Some(bias), true) => {
                out.iter_mut().zip(&bias[j0..]).for_each(|(v, b)| *v = (*v + b).max(0.0));
            }
            (Some(bias), false) => out.iter_mut().zip(&bias[j0..]).for_each(|(v, b)| *v += b),
            (None, true) => out.iter_mut().for_each(|v| *v = v.max(0.0)),
            (None, false) => {}
        }
    }

    fn is_identity(&self) -> bool {
        self.bias.is_none() && !self.relu
    }
}

/// `c = alpha · op(a) · op(b) + beta · c`, with `c` row-major `m × n`.
///
/// # Panics
/// If the shapes disagree or a buffer is shorter than its shape: a shape bug
/// in the learner, never a consequence of input data.
pub fn gemm(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
    gemm_then(alpha, a, b, beta, c, Epilogue::default());
}

/// [`gemm`], then `epilogue` on C.
///
/// # Panics
/// As [`gemm`], and if the bias is shorter than C's columns.
pub fn gemm_then(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32], epilogue: Epilogue<'_>) {
    if let Some(bias) = epilogue.bias {
        assert!(bias.len() >= b.op_cols(), "gemm: bias shorter than C's columns");
    }
    if Precision::current() == Precision::Bf16 && a.op_rows().min(a.op_cols()).min(b.op_cols()) >= BF16_MIN_DIM {
        let (m, k, n) = (a.op_rows(), a.op_cols(), b.op_cols());
        assert_eq!(b.op_rows(), k, "gemm: inner dimensions differ ({m}×{k} · {}×{n})", b.op_rows());
        crate::gemm_accounting::counted(m, k, n, || crate::gemm_bf16::gemm_bf16(alpha, a, b, beta, c, epilogue));
        return;
    }
    gemm_f32(alpha, a, b, beta, c);
    if !epilogue.is_identity() {
        let n = b.op_cols();
        epilogue.apply_rows(&mut c[..a.op_rows() * n], n);
    }
}

/// The f32 product (the `gemm` crate, or row-wise axpy for a few rows).
fn gemm_f32(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32]) {
    let (m, k) = (a.op_rows(), a.op_cols());
    let n = b.op_cols();
    assert_eq!(b.op_rows(), k, "gemm: inner dimensions differ ({m}×{k} · {}×{n})", b.op_rows());
    assert!(a.data.len() >= a.rows * a.cols, "gemm: A shorter than its shape");
    assert!(b.data.len() >= b.rows * b.cols, "gemm: B shorter than its shape");
    assert!(c.len() >= m * n, "gemm: C shorter than {m}×{n}");
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        c[..m * n].iter_mut().for_each(|v| *v *= beta);
        return;
    }
    if m <= SMALL_ROWS && k <= SMALL_ROWS_MAX_INNER && !b.transposed {
        small_rows(alpha, a, b, beta, c, m, k, n);
        return;
    }
    // The raw kernel stays inside this function, after the shape checks its
    // safety rests on.
    crate::gemm_accounting::counted(m, k, n, || {
        let (rsa, csa) = a.strides();
        let (rsb, csb) = b.strides();
        #[allow(unsafe_code)]
        // SAFETY: the asserts above guarantee that every element addressed
        // through these strides lies inside `a.data`, `b.data` and `c`, and `c` is
        // borrowed mutably, so it cannot alias `a` or `b`. `gemm::gemm` computes
        // `dst = α·dst + β·lhs·rhs` (reading `dst` only if asked), so our
        // (alpha, beta) go in as (beta, alpha).
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                c.as_mut_ptr(),
                1,
                n as isize,
                beta != 0.0,
                a.data.as_ptr(),
                csa,
                rsa,
                b.data.as_ptr(),
                csb,
                rsb,
                beta,
                alpha,
                false,
                false,
                false,
                gemm::Parallelism::None,
            );
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                c[i * n + j] = (0..k).map(|p| a[i * k + p] * b[p * n + j]).sum();
            }
        }
        c
    }

    fn transpose(x: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        (0..cols).flat_map(|j| (0..rows).map(move |i| x[i * cols + j])).collect()
    }

    #[test]
    fn all_transpose_combinations_match_the_naive_product() {
        let (m, k, n) = (5, 3, 4);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        let expected = naive(&a, &b, m, k, n);
        let at = transpose(&a, m, k);
        let bt = transpose(&b, k, n);
        for (am, bm) in [
            (Mat::new(&a, m, k), Mat::new(&b, k, n)),
            (Mat::new(&at, k, m).t(), Mat::new(&b, k, n)),
            (Mat::new(&a, m, k), Mat::new(&bt, n, k).t()),
            (Mat::new(&at, k, m).t(), Mat::new(&bt, n, k).t()),
        ] {
            let mut c = vec![1.0; m * n];
            gemm(2.0, am, bm, 0.5, &mut c);
            for (got, want) in c.iter().zip(&expected) {
                assert!((got - (2.0 * want + 0.5)).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn the_few_rows_path_matches_the_naive_product() {
        // A short inner dimension (the axpy path) and a long one (a few rows
        // of a weight gradient over many batch rows: the packing GEMM).
        for (m, k, n) in [(2, 7, 5), (4, SMALL_ROWS_MAX_INNER + 77, 9)] {
            let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.5).sin()).collect();
            let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.3).cos()).collect();
            let expected = naive(&a, &b, m, k, n);
            let at = transpose(&a, m, k);
            for am in [Mat::new(&a, m, k), Mat::new(&at, k, m).t()] {
                let mut c = vec![2.0; m * n];
                gemm(1.5, am, Mat::new(&b, k, n), 0.25, &mut c);
                for (got, want) in c.iter().zip(&expected) {
                    assert!((got - (1.5 * want + 0.5)).abs() < 1e-5 * (k as f32).sqrt(), "({m}, {k}, {n})");
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "inner dimensions")]
    fn shape_errors_are_caught() {
        let a = [0.0; 6];
        let mut c = [0.0; 4];
        gemm(1.0, Mat::new(&a, 2, 3), Mat::new(&a, 2, 3), 0.0, &mut c);
    }
}
