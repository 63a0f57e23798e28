//! GEMM on the learner's shapes, through the one seam every layer uses
//! (`stride_policy::gemm`). Throughput is reported in FLOP (2·m·k·n per call),
//! so divan's items/s column reads as FLOP/s.
//!
//! ```sh
//! cargo bench -p stride-policy --bench gemm
//! ```

use stride_policy::gemm::{Mat, gemm};

fn main() {
    divan::main();
}

/// (m, k, n) of the products in one CQL update at batch 256 with 10 CQL
/// actions (each critic sees 2·256 TD and data rows plus 3·10·256 CQL rows = 8192):
/// the critics' hidden layers at 256 and 64 units, and the policy's first layer.
const SHAPES: [(usize, usize, usize); 4] = [(8192, 256, 256), (8192, 64, 64), (8192, 5, 256), (256, 256, 256)];

#[divan::bench(args = SHAPES)]
fn forward(bencher: divan::Bencher, (m, k, n): (usize, usize, usize)) {
    let a: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    bencher
        .counter(divan::counter::ItemsCount::new(2 * m * k * n))
        .bench_local(|| gemm(1.0, Mat::new(&a, m, k), Mat::new(&b, k, n), 0.0, divan::black_box(&mut c)));
}

/// The weight gradient `Xᵀ · dY` of the same layers (a transposed operand).
#[divan::bench(args = SHAPES)]
fn weight_gradient(bencher: divan::Bencher, (m, k, n): (usize, usize, usize)) {
    let x: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let dy: Vec<f32> = (0..m * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let mut dw = vec![0.0f32; k * n];
    bencher
        .counter(divan::counter::ItemsCount::new(2 * m * k * n))
        .bench_local(|| gemm(1.0, Mat::new(&x, m, k).t(), Mat::new(&dy, m, n), 0.0, divan::black_box(&mut dw)));
}

/// Which of a layer's three products.
#[derive(Debug, Clone, Copy)]
enum Product {
    /// `X · W`.
    Forward,
    /// `Xᵀ · dY`.
    WeightGradient,
    /// `dY · Wᵀ`.
    InputGradient,
}

/// Each product of a layer in bf16 (`stride_policy::gemm_bf16`) and in f32, on
/// the critics' hidden layers: (m, k, n) = (8192, h, h).
#[divan::bench(args = [(Product::Forward, 256), (Product::WeightGradient, 256), (Product::InputGradient, 256), (Product::Forward, 64), (Product::WeightGradient, 64), (Product::InputGradient, 64)], consts = [false, true])]
fn layer_product<const BF16: bool>(bencher: divan::Bencher, (product, h): (Product, usize)) {
    use stride_policy::gemm::Precision;
    if BF16 && !stride_policy::gemm_bf16::available() {
        return;
    }
    let (m, k, n) = (8192, h, h);
    let x: Vec<f32> = (0..m * k).map(|i| (i % 13) as f32 * 0.01).collect();
    let w: Vec<f32> = (0..k * n).map(|i| (i % 7) as f32 * 0.01).collect();
    let dy: Vec<f32> = (0..m * n).map(|i| (i % 5) as f32 * 0.01).collect();
    let (mut y, mut dw, mut dx) = (vec![0.0f32; m * n], vec![0.0f32; k * n], vec![0.0f32; m * k]);
    let precision = if BF16 { Precision::Bf16 } else { Precision::F32 };
    bencher.counter(divan::counter::ItemsCount::new(2 * m * k * n)).bench_local(|| {
        precision.run(|| match product {
            Product::Forward => gemm(1.0, Mat::new(&x, m, k), Mat::new(&w, k, n), 0.0, divan::black_box(&mut y)),
            Product::WeightGradient => {
                gemm(1.0, Mat::new(&x, m, k).t(), Mat::new(&dy, m, n), 0.0, divan::black_box(&mut dw))
            }
            Product::InputGradient => {
                gemm(1.0, Mat::new(&dy, m, n), Mat::new(&w, k, n).t(), 0.0, divan::black_box(&mut dx))
            }
        })
    });
}
