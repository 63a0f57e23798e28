//! The learner's GEMM shapes through three maintained Rust kernels, one thread
//! each, in one run: `matrixmultiply` (what `stride_policy::gemm` calls),
//! `gemm` 0.19 with its AVX-512 kernels (`x86-v4`; what candle uses) and
//! `faer` 0.24 (`Par::Seq`). Every product is checked against the others
//! before it is timed.
//!
//! ```sh
//! cd bench/gemm-kernels && cargo run --release -- --seconds 2
//! ```
//!
//! Shapes (m × k · k × n, row-major f32, as in one CQL update at batch 256
//! with 10 CQL actions: the critics see 2·256 + 3·10·256 = 8192 rows):
//! forward `X·W`, input gradient `dY·Wᵀ`, weight gradient `Xᵀ·dY`.

use std::time::Instant;

#[derive(Clone, Copy, Debug)]
enum Op {
    /// `C[m,n] = A[m,k] · B[k,n]`
    Forward,
    /// `C[m,n] = A[m,k] · B[n,k]ᵀ`
    InputGradient,
    /// `C[m,n] = A[k,m]ᵀ · B[k,n]`
    WeightGradient,
}

#[derive(Clone, Copy, Debug)]
enum Kernel {
    MatrixMultiply,
    Gemm,
    Faer,
}

/// (row stride, column stride) of op(X) for X stored row-major `rows × cols`.
fn strides(transposed: bool, cols: usize) -> (isize, isize) {
    if transposed { (1, cols as isize) } else { (cols as isize, 1) }
}

struct Problem {
    op: Op,
    m: usize,
    k: usize,
    n: usize,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl Problem {
    fn new(op: Op, m: usize, k: usize, n: usize) -> Self {
        let a = (0..m * k).map(|i| ((i * 13) % 31) as f32 * 0.01 - 0.15).collect();
        let b = (0..k * n).map(|i| ((i * 7) % 29) as f32 * 0.01 - 0.14).collect();
        Self { op, m, k, n, a, b }
    }

    /// (transposed A, stored cols of A, transposed B, stored cols of B)
    fn layout(&self) -> (bool, usize, bool, usize) {
        match self.op {
            Op::Forward => (false, self.k, false, self.n),
            Op::InputGradient => (false, self.k, true, self.k),
            Op::WeightGradient => (true, self.m, false, self.n),
        }
    }

    /// One product through `kernel`. The `matrixmultiply` and `gemm` calls are
    /// the ones `stride_policy::gemm` made and makes (same strides, same
    /// argument order): this crate stays outside the workspace, so it times the
    /// kernels directly rather than through the seam.
    fn run(&self, kernel: Kernel, c: &mut [f32]) {
        let (m, k, n) = (self.m, self.k, self.n);
        let (ta, a_cols, tb, b_cols) = self.layout();
        let (rsa, csa) = strides(ta, a_cols);
        let (rsb, csb) = strides(tb, b_cols);
        match kernel {
            // SAFETY (both): strides address only elements inside `a`, `b`
            // (sized m·k and k·n) and `c` (m·n, borrowed mutably).
            Kernel::MatrixMultiply => unsafe {
                matrixmultiply::sgemm(
                    m,
                    k,
                    n,
                    1.0,
                    self.a.as_ptr(),
                    rsa,
                    csa,
                    self.b.as_ptr(),
                    rsb,
                    csb,
                    0.0,
                    c.as_mut_ptr(),
                    n as isize,
                    1,
                )
            },
            Kernel::Gemm => unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    c.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    self.a.as_ptr(),
                    csa,
                    rsa,
                    self.b.as_ptr(),
                    csb,
                    rsb,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    gemm::Parallelism::None,
                )
            },
            Kernel::Faer => {
                let a = if ta {
                    faer::MatRef::from_row_major_slice(&self.a, k, m).transpose()
                } else {
                    faer::MatRef::from_row_major_slice(&self.a, m, k)
                };
                let b = if tb {
                    faer::MatRef::from_row_major_slice(&self.b, n, k).transpose()
                } else {
                    faer::MatRef::from_row_major_slice(&self.b, k, n)
                };
                let dst = faer::MatMut::from_row_major_slice_mut(c, m, n);
                faer::linalg::matmul::matmul(dst, faer::Accum::Replace, a, b, 1.0f32, faer::Par::Seq);
            }
        }
    }
}

fn gflops(p: &Problem, kernel: Kernel, seconds: f64) -> f64 {
    let mut c = vec![0.0f32; p.m * p.n];
    for _ in 0..3 {
        p.run(kernel, &mut c);
    }
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        p.run(kernel, &mut c);
        calls += 1;
    }
    std::hint::black_box(&c);
    2.0 * (p.m * p.k * p.n) as f64 * calls as f64 / start.elapsed().as_secs_f64() / 1e9
}

fn main() {
    let seconds: f64 = std::env::args()
        .skip_while(|a| a != "--seconds")
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0);
    let kernels = [Kernel::MatrixMultiply, Kernel::Gemm, Kernel::Faer];
    let shapes = [
        (Op::Forward, 8192, 256, 256),
        (Op::InputGradient, 8192, 256, 256),
        (Op::WeightGradient, 256, 8192, 256),
        (Op::Forward, 8192, 64, 64),
        (Op::InputGradient, 8192, 64, 64),
        (Op::WeightGradient, 64, 8192, 64),
        (Op::Forward, 8192, 5, 256),
        (Op::Forward, 256, 256, 256),
    ];
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| c.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned()))
        .unwrap_or_default();
    println!(
        "CPU: {model}; avx512f {}, fma {}; one thread; {seconds} s per cell",
        std::arch::is_x86_feature_detected!("avx512f"),
        std::arch::is_x86_feature_detected!("fma")
    );
    println!("\n| shape (m × k · k × n) | matrixmultiply 0.3.11 | gemm 0.19 (x86-v4) | faer 0.24 (Par::Seq) |\n|---|---|---|---|");
    for (op, m, k, n) in shapes {
        let p = Problem::new(op, m, k, n);
        // The three kernels agree before any is timed.
        let results: Vec<Vec<f32>> = kernels
            .iter()
            .map(|&kernel| {
                let mut c = vec![f32::NAN; m * n];
                p.run(kernel, &mut c);
                c
            })
            .collect();
        for (kernel, c) in kernels.iter().zip(&results).skip(1) {
            let worst = c.iter().zip(&results[0]).map(|(x, y)| (x - y).abs() / (1.0 + y.abs())).fold(0.0f32, f32::max);
            assert!(worst < 1e-4, "{kernel:?} differs from matrixmultiply on {op:?} {m}×{k}·{k}×{n}: {worst}");
        }
        let rates: Vec<String> = kernels.iter().map(|&kernel| format!("{:.1}", gflops(&p, kernel, seconds))).collect();
        println!("| {op:?} {m} × {k} · {k} × {n} | {} | {} | {} |", rates[0], rates[1], rates[2]);
    }
}
