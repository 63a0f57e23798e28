//! bf16 matrix products with f32 accumulation, on CPUs with AVX512-BF16.
//!
//! Mixed precision as large models are trained: the operands of
//! `C = α · op(A) · op(B) + β · C` are rounded to bfloat16 (round to nearest
//! even, 8 bits of mantissa), their products are summed in f32 by
//! `vdpbf16ps` (two bf16 products per f32 lane per instruction, twice the work
//! of an f32 FMA), and C stays f32. What the caller keeps (weights, gradients,
//! Adam's moments, losses) stays f32: only the operands of the product are
//! rounded. [`crate::gemm::gemm`] sends a product here when the calling
//! thread asked for bf16 ([`crate::gemm::Precision`]) and this CPU has the
//! instructions ([`available`]).
//!
//! The kernel reads both operands as u32 *pairs*: two consecutive k of one
//! row of op(A) (broadcast to every lane) and, for op(B), two consecutive k of
//! 32 columns (two registers). Packing makes the pairs in one vectorised pass
//! that also rounds to bf16: along a stored row where k runs along memory
//! (`pack_row`), or across two stored rows where k runs down the rows
//! (`pack_two_rows`, one conversion and one lane permutation per 16
//! columns). The learner's big operands (activations and their gradients,
//! thousands of rows) only ever need one of these two; the small weight
//! matrix is transposed when its pairs run the wrong way.
//!
//! # Layout
//! - [`available`] — whether this CPU has AVX512-BF16 (with AVX-512F/BW).
//! - [`gemm_bf16`] — the product, for shapes [`crate::gemm::gemm`] has checked.
//! - `pack_a`, `pack_b` — op(A) and op(B) as pairs, padded to whole tiles.
//! - `pack_row`, `pack_two_rows` — the two vectorised conversions.
//! - [`round_to_bf16`] — what an operand becomes.
//! - `kernel` — one 12 × 32 tile of C in 24 registers.
#![allow(unsafe_code)]

use std::cell::RefCell;

use crate::gemm::{Epilogue, Mat};

/// Rows of C per register tile.
const MR: usize = 12;
/// Columns of C per register tile (two 16-lane registers).
const NR: usize = 32;
/// k pairs per block: a 256-pair panel of B (32 columns, 32 KB) and a 12-row
/// strip of A (12 KB) stay in a 48 KB L1 while the tile is computed (256
/// measured 0–3 % above 128 on the learner's products, most on the weight
/// gradient, whose k of 8192 rows is cut into fewer blocks).
const KCP: usize = 256;
/// Rows of A per block, so that a block of packed A (120 KB at 256 pairs) is
/// reused from L2 for every column panel.
const MC: usize = 120;

/// Whether this CPU can run [`gemm_bf16`].
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16")
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Packed operands, reused by each thread from call to call.
#[derive(Default)]
struct Scratch {
    a: Vec<u32>,
    b: Vec<u32>,
    transposed: Vec<u32>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

/// `c = alpha · op(a) · op(b) + beta · c` with bf16 operands and f32 sums.
///
/// The caller ([`crate::gemm::gemm_then`]) has checked the shapes and that
/// [`available`] holds; `c` is row-major `m × n`. `epilogue` is applied to
/// each tile as its last k block is written.
pub fn gemm_bf16(alpha: f32, a: Mat<'_>, b: Mat<'_>, beta: f32, c: &mut [f32], epilogue: Epilogue<'_>) {
    assert!(available(), "gemm_bf16 called on a CPU without AVX512-BF16");
    let (m, k) = a.op_shape();
    let n = b.op_shape().1;
    assert_eq!(b.op_shape().0, k, "gemm_bf16: inner dimensions differ");
    assert!(a.data.len() >= a.rows * a.cols && b.data.len() >= b.rows * b.cols && c.len() >= m * n);
    if m == 0 || n == 0 || k == 0 {
        // The f32 entry point handles these before it gets here.
        return;
    }
    SCRATCH.with_borrow_mut(|scratch| {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `available()` was asserted above, so the target features the
        // callee is compiled for are present; the shapes were checked against
        // the buffers' lengths above, and every index the callee forms stays
        // inside the padded scratch buffers it sizes itself.
        unsafe {
            x86::product(alpha, a, b, beta, c, (m, k, n), epilogue, scratch);
        }
    });
}

/// Number of whole `step`s that cover `x`.
fn round_up(x: usize, step: usize) -> usize {
    x.div_ceil(step) * step
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{Epilogue, KCP, MC, MR, Mat, NR, Scratch, round_up};

    /// op(A) as pairs: element (row i, pair q) at `data[i * rs + q * qs]`.
    struct PackedA {
        rs: usize,
        qs: usize,
    }

    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn product(
        alpha: f32,
        a: Mat<'_>,
        b: Mat<'_>,
        beta: f32,
        c: &mut [f32],
        (m, k, n): (usize, usize, usize),
        epilogue: Epilogue<'_>,
        scratch: &mut Scratch,
    ) {
        let pairs = k.div_ceil(2);
        let (m_pad, n_pad) = (round_up(m, MR), round_up(n, NR));
        let layout = pack_a(a, m, k, m_pad, pairs, &mut scratch.a);
        pack_b(b, k, n, n_pad, pairs, &mut scratch.b, &mut scratch.transposed);
        let (pa, pb) = (scratch.a.as_ptr(), scratch.b.as_ptr());
        let mut tile = [0f32; MR * NR];
        for q0 in (0..pairs).step_by(KCP) {
            let q_count = KCP.min(pairs - q0);
            // Later k blocks add to what the first one wrote; the last applies the epilogue.
            let beta = if q0 == 0 { beta } else { 1.0 };
            let last = q0 + q_count == pairs;
            for i_block in (0..m).step_by(MC) {
                let i_end = (i_block + MC).min(m);
                for j0 in (0..n).step_by(NR) {
                    let cols = NR.min(n - j0);
                    for i0 in (i_block..i_end).step_by(MR) {
                        let rows = MR.min(m - i0);
                        // SAFETY: packed A has `m_pad` rows of `pairs` pairs and packed
                        // B `pairs` rows of `n_pad` columns, so the tile at (i0, j0)
                        // over pairs q0 .. q0 + q_count is inside both.
                        unsafe {
                            kernel(
                                q_count,
                                pa.add(i0 * layout.rs + q0 * layout.qs),
                                layout.rs,
                                layout.qs,
                                pb.add(q0 * n_pad + j0),
                                n_pad,
                                &mut tile,
                            );
                        }
                        write_tile(&tile, c, n, (i0, j0, rows, cols), alpha, beta);
                        if last {
                            for r in 0..rows {
                                epilogue.apply(&mut c[(i0 + r) * n + j0..(i0 + r) * n + j0 + cols], j0);
                            }
                        }
                    }
                }
            }
        }
    }

    /// `c[i0.., j0..] = alpha · tile + beta · c` over the valid part of the tile
    /// (`beta == 0` never reads `c`, which may hold anything).
    #[inline(always)]
    fn write_tile(
        tile: &[f32; MR * NR],
        c: &mut [f32],
        n: usize,
        (i0, j0, rows, cols): (usize, usize, usize, usize),
        alpha: f32,
        beta: f32,
    ) {
        for r in 0..rows {
            let out = &mut c[(i0 + r) * n + j0..(i0 + r) * n + j0 + cols];
            let sums = &tile[r * NR..r * NR + cols];
            if beta == 0.0 {
                for (o, s) in out.iter_mut().zip(sums) {
                    *o = alpha * s;
                }
            } else {
                for (o, s) in out.iter_mut().zip(sums) {
                    *o = alpha * s + beta * *o;
                }
            }
        }
    }

    /// One `MR × NR` tile of op(A) · op(B) over `q_count` pairs of k, into `tile`.
    ///
    /// # Safety
    /// `pa` must address `MR` rows of `q_count` pairs through (`rs`, `qs`), `pb`
    /// `q_count` rows of `NR` pairs `bqs` apart, and the CPU must have AVX512-BF16.
    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    unsafe fn kernel(
        q_count: usize,
        pa: *const u32,
        rs: usize,
        qs: usize,
        pb: *const u32,
        bqs: usize,
        tile: &mut [f32; MR * NR],
    ) {
        let mut acc = [[_mm512_setzero_ps(); 2]; MR];
        let mut rows = [pa; MR];
        for (r, row) in rows.iter_mut().enumerate() {
            // SAFETY: row r < MR of packed A (the caller's contract).
            *row = unsafe { pa.add(r * rs) };
        }
        let mut b = pb;
        for _ in 0..q_count {
            // SAFETY: `b` addresses NR = 32 pairs of this k pair (the caller's contract).
            let (b0, b1) = unsafe {
                (
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(b.cast())),
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_loadu_si512(b.wrapping_add(16).cast())),
                )
            };
            for r in 0..MR {
                // SAFETY: `rows[r]` addresses this row's current pair; both
                // types are 512-bit vectors, the pair's two bf16 in every
                // 32-bit lane. (An intrinsic load: a plain read would carry a
                // per-read alignment check in the dev profile's debug builds.)
                let a = unsafe {
                    std::mem::transmute::<__m512i, __m512bh>(_mm512_broadcastd_epi32(_mm_loadu_si32(rows[r].cast())))
                };
                acc[r][0] = _mm512_dpbf16_ps(acc[r][0], a, b0);
                acc[r][1] = _mm512_dpbf16_ps(acc[r][1], a, b1);
                rows[r] = rows[r].wrapping_add(qs);
            }
            b = b.wrapping_add(bqs);
        }
        for (r, sums) in acc.iter().enumerate() {
            // SAFETY: `tile` holds MR × NR floats; row r's 32 start at r · NR.
            unsafe {
                _mm512_storeu_ps(tile.as_mut_ptr().add(r * NR), sums[0]);
                _mm512_storeu_ps(tile.as_mut_ptr().add(r * NR + 16), sums[1]);
            }
        }
    }

    /// Grows `buffer` to `len` (zeros, once); what it held stays. Rows and
    /// columns of padding are left as they are: the tiles they feed are never
    /// written to C, and filling them every call measured 3.5 % of an update.
    fn at_least(buffer: &mut Vec<u32>, len: usize) {
        if buffer.len() < len {
            buffer.resize(len, 0);
        }
    }

    /// Packs op(A) (`m × k`) as `m_pad` rows of `pairs` pairs (rows past `m`
    /// hold whatever they held).
    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    fn pack_a(a: Mat<'_>, m: usize, k: usize, m_pad: usize, pairs: usize, out: &mut Vec<u32>) -> PackedA {
        at_least(out, m_pad * pairs);
        if a.transposed {
            // Stored `k × m`: k runs down the stored rows, so rows 2q and 2q + 1
            // give pair q of every op(A) row at once. Layout [pair][row].
            for q in 0..pairs {
                let first = &a.data[2 * q * m..2 * q * m + m];
                let second = (2 * q + 1 < k).then(|| &a.data[(2 * q + 1) * m..(2 * q + 2) * m]);
                pack_two_rows(first, second, &mut out[q * m_pad..q * m_pad + m]);
            }
            PackedA { rs: 1, qs: m_pad }
        } else {
            // Stored `m × k`: k runs along each row. Layout [row][pair].
            for i in 0..m {
                pack_row(&a.data[i * k..i * k + k], &mut out[i * pairs..(i + 1) * pairs]);
            }
            PackedA { rs: pairs, qs: 1 }
        }
    }

    /// Packs op(B) (`k × n`) as `pairs` rows of `n_pad` pairs (columns past
    /// `n` hold whatever they held).
    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    fn pack_b(
        b: Mat<'_>,
        k: usize,
        n: usize,
        n_pad: usize,
        pairs: usize,
        out: &mut Vec<u32>,
        transposed: &mut Vec<u32>,
    ) {
        at_least(out, pairs * n_pad);
        if b.transposed {
            // Stored `n × k` (a weight matrix used transposed): pairs run along
            // the stored rows; make them, then transpose the (small) pair matrix.
            at_least(transposed, n * pairs);
            for j in 0..n {
                pack_row(&b.data[j * k..j * k + k], &mut transposed[j * pairs..(j + 1) * pairs]);
            }
            for j in 0..n {
                for q in 0..pairs {
                    out[q * n_pad + j] = transposed[j * pairs + q];
                }
            }
        } else {
            for q in 0..pairs {
                let first = &b.data[2 * q * n..2 * q * n + n];
                let second = (2 * q + 1 < k).then(|| &b.data[(2 * q + 1) * n..(2 * q + 2) * n]);
                pack_two_rows(first, second, &mut out[q * n_pad..q * n_pad + n]);
            }
        }
    }

    /// `out[q] = (bf16(row[2q]), bf16(row[2q + 1]))`, low half first; an odd
    /// row's last pair has a zero high half. `out.len() == row.len().div_ceil(2)`.
    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    pub(super) fn pack_row(row: &[f32], out: &mut [u32]) {
        assert_eq!(out.len(), row.len().div_ceil(2));
        let mut chunks = row.chunks_exact(32);
        let mut dst = out.chunks_exact_mut(16);
        for (src, dst) in (&mut chunks).zip(&mut dst) {
            // SAFETY: `src` holds 32 floats and `dst` 16 u32 (64 bytes).
            unsafe {
                let lo = _mm512_loadu_ps(src.as_ptr());
                let hi = _mm512_loadu_ps(src.as_ptr().add(16));
                // bf16 lanes 0..16 from `lo`, 16..32 from `hi`: row order.
                let packed = std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                _mm512_storeu_si512(dst.as_mut_ptr().cast(), packed);
            }
        }
        let tail = chunks.remainder();
        let done = row.len() - tail.len();
        let out_tail = &mut out[done / 2..];
        for (q, o) in out_tail.iter_mut().enumerate() {
            let low = bf16_bits(tail[2 * q]);
            let high = tail.get(2 * q + 1).map_or(0, |&x| bf16_bits(x));
            *o = u32::from(low) | (u32::from(high) << 16);
        }
    }

    /// `out[j] = (bf16(first[j]), bf16(second[j]))`, low half first; no second
    /// row (an odd k's last pair) gives zero high halves.
    #[target_feature(enable = "avx512bf16,avx512f,avx512bw")]
    pub(super) fn pack_two_rows(first: &[f32], second: Option<&[f32]>, out: &mut [u32]) {
        let n = first.len();
        assert!(out.len() == n && second.is_none_or(|s| s.len() == n));
        // Lane 2t takes element t of `first` (lanes 0..16 after the
        // conversion), lane 2t + 1 element t of `second` (lanes 16..32).
        const ORDER: [i16; 32] = {
            let mut order = [0i16; 32];
            let mut t = 0;
            while t < 16 {
                order[2 * t] = t as i16;
                order[2 * t + 1] = 16 + t as i16;
                t += 1;
            }
            order
        };
        // SAFETY: ORDER is 64 bytes.
        let interleave = unsafe { _mm512_loadu_si512(ORDER.as_ptr().cast()) };
        let whole = n - n % 16;
        for j in (0..whole).step_by(16) {
            // SAFETY: j + 16 <= n for both rows and for `out`.
            unsafe {
                let lo = _mm512_loadu_ps(first.as_ptr().add(j));
                let hi = match second {
                    Some(s) => _mm512_loadu_ps(s.as_ptr().add(j)),
                    None => _mm512_setzero_ps(),
                };
                let packed = std::mem::transmute::<__m512bh, __m512i>(_mm512_cvtne2ps_pbh(hi, lo));
                let pairs = _mm512_permutexvar_epi16(interleave, packed);
                _mm512_storeu_si512(out.as_mut_ptr().add(j).cast(), pairs);
            }
        }
        for j in whole..n {
            let high = second.map_or(0, |s| bf16_bits(s[j]));
            out[j] = u32::from(bf16_bits(first[j])) | (u32::from(high) << 16);
        }
    }

    /// `x` rounded to bf16 as `vcvtne2ps2bf16` rounds it (for the tails the
    /// vector loops leave).
    fn bf16_bits(x: f32) -> u16 {
        (super::round_to_bf16(x).to_bits() >> 16) as u16
    }
}

/// `x` rounded to bf16 and back: what an operand of [`gemm_bf16`] becomes.
/// Nearest, ties to even; subnormals become a signed zero and NaN stays a
/// quiet NaN, as `vcvtne2ps2bf16` does.
pub fn round_to_bf16(x: f32) -> f32 {
    let bits = x.to_bits();
    if x.is_nan() {
        return f32::from_bits((bits | 0x0040_0000) & 0xFFFF_0000);
    }
    if x.is_subnormal() {
        return f32::from_bits(bits & 0x8000_0000);
    }
    f32::from_bits(bits.wrapping_add(0x7FFF + ((bits >> 16) & 1)) & 0xFFFF_0000)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// op(A) · op(B) in f64 from bf16-rounded operands: the exact answer the
    /// kernel's f32 sums approximate.
    fn reference(a: Mat<'_>, b: Mat<'_>) -> Vec<f64> {
        let (m, k) = a.op_shape();
        let n = b.op_shape().1;
        let at = |i: usize, p: usize| f64::from(round_to_bf16(a.at(i, p)));
        let bt = |p: usize, j: usize| f64::from(round_to_bf16(b.at(p, j)));
        (0..m).flat_map(|i| (0..n).map(move |j| (0..k).map(|p| at(i, p) * bt(p, j)).sum())).collect()
    }

    fn values(len: usize, seed: f32) -> Vec<f32> {
        (0..len).map(|i| ((i as f32 + seed) * 0.731).sin() * 2.0).collect()
    }

    #[test]
    fn every_transpose_and_ragged_shape_matches_the_bf16_reference() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX512-BF16");
            return;
        }
        // Shapes off every tile, block and vector boundary: odd k, k past one
        // block of pairs, m past one row block, n under and over a column tile.
        for &(m, k, n) in
            &[(1, 1, 1), (13, 7, 33), (12, 2, 32), (125, 257, 47), (30, 300, 16), (7, 31, 65), (40, 601, 40)]
        {
            let a = values(m * k, 1.0);
            let b = values(k * n, 2.0);
            let at: Vec<f32> = (0..k).flat_map(|p| (0..m).map(move |i| (i, p))).map(|(i, p)| a[i * k + p]).collect();
            let bt: Vec<f32> = (0..n).flat_map(|j| (0..k).map(move |p| (p, j))).map(|(p, j)| b[p * n + j]).collect();
            let pairs = [
                (Mat::new(&a, m, k), Mat::new(&b, k, n)),
                (Mat::new(&at, k, m).t(), Mat::new(&b, k, n)),
                (Mat::new(&a, m, k), Mat::new(&bt, n, k).t()),
                (Mat::new(&at, k, m).t(), Mat::new(&bt, n, k).t()),
            ];
            for (am, bm) in pairs {
                let want = reference(am, bm);
                let old = values(m * n, 3.0);
                let mut c = old.clone();
                gemm_bf16(1.5, am, bm, 0.25, &mut c, Epilogue::default());
                for (idx, ((got, want), old)) in c.iter().zip(&want).zip(&old).enumerate() {
                    let want = 1.5 * want + 0.25 * f64::from(*old);
                    // f32 sums of k bf16 products: error well under 1e-5 relative to the sum's scale.
                    let scale = (k as f64).sqrt() * 4.0;
                    assert!(
                        (f64::from(*got) - want).abs() < 1e-5 * scale,
                        "({m}, {k}, {n}) transposed ({}, {}) at {idx}: {got} vs {want}",
                        am.transposed,
                        bm.transposed
                    );
                }
                // beta = 0 ignores what C held, NaN included; the epilogue (bias,
                // ReLU) applies once, after the last k block.
                let bias = values(n, 4.0);
                let mut c = vec![f32::NAN; m * n];
                gemm_bf16(1.0, am, bm, 0.0, &mut c, Epilogue { bias: Some(&bias), relu: true });
                let want = reference(am, bm);
                for (idx, got) in c.iter().enumerate() {
                    let expected = (want[idx] + f64::from(bias[idx % n])).max(0.0);
                    assert!(
                        (f64::from(*got) - expected).abs() < 1e-4 * (k as f64).sqrt() * 4.0,
                        "({m}, {k}, {n}) at {idx}"
                    );
                }
            }
        }
    }

    #[test]
    fn packing_rounds_to_nearest_even_like_the_hardware() {
        if !available() {
            eprintln!("skipped: this CPU has no AVX512-BF16");
            return;
        }
        // Halfway cases, both parities, subnormals, infinities, signs.
        let mut row: Vec<f32> = vec![
            1.0 + 1.0 / 256.0,
            1.0 + 3.0 / 256.0,
            -1.0 - 1.0 / 256.0,
            f32::MIN_POSITIVE / 3.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            0.1,
            f32::NAN,
            -f32::MIN_POSITIVE,
        ];
        row.extend(values(57, 9.0));
        let mut vector = vec![0u32; row.len().div_ceil(2)];
        // SAFETY: the features were checked above.
        unsafe { x86::pack_row(&row, &mut vector) };
        for (q, pair) in vector.iter().enumerate() {
            for (half, bits) in [(0, *pair & 0xFFFF), (1, *pair >> 16)] {
                let Some(&x) = row.get(2 * q + half) else { continue };
                let (got, want) = (f32::from_bits(bits << 16), round_to_bf16(x));
                assert!(
                    got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                    "element {}: {x}",
                    2 * q + half
                );
            }
        }
    }
}
