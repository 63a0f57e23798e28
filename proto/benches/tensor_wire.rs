//! Encode + decode of one 256-row pendulum batch (the nine f32 columns of a
//! `Batch`: obs 3, act 1) as stride sends it, tensors of little-endian `bytes`
//! (`stride_proto::tensor`), against packed `repeated float`, the obvious
//! alternative. Provenance columns are the same in both and left out.
//!
//! ```sh
//! cargo bench -p stride-proto --bench tensor_wire
//! ```

use prost::Message as _;
use stride_proto::pb;

fn main() {
    divan::main();
}

/// The same tensor as packed `repeated float`.
#[derive(Clone, PartialEq, prost::Message)]
struct PackedTensor {
    #[prost(uint32, repeated, tag = "1")]
    shape: Vec<u32>,
    #[prost(float, repeated, tag = "2")]
    data: Vec<f32>,
}

const ROWS: u32 = 256;

/// Shapes of obs, act, reward, discount, next_obs, next_act, next_act_valid, dt, gamma.
fn columns() -> Vec<(Vec<u32>, Vec<f32>)> {
    let widths = [Some(3), Some(1), None, None, Some(3), Some(1), None, None, None];
    widths
        .iter()
        .enumerate()
        .map(|(c, w)| {
            let shape = w.map_or(vec![ROWS], |w| vec![ROWS, w]);
            let len = shape.iter().product::<u32>() as usize;
            (shape, (0..len).map(|i| ((i * 7 + c) % 97) as f32 * 0.013 - 0.6).collect())
        })
        .collect()
}

#[divan::bench]
fn bytes_tensors(bencher: divan::Bencher) {
    let columns = columns();
    bencher.bench_local(|| {
        let mut encoded = Vec::new();
        for (shape, data) in &columns {
            stride_proto::tensor::from_f32(shape, data).encode_length_delimited(&mut encoded).expect("fits");
        }
        let mut cursor = encoded.as_slice();
        while !cursor.is_empty() {
            let t = pb::Tensor::decode_length_delimited(&mut cursor).expect("decodes");
            divan::black_box(stride_proto::tensor::to_f32("t", &t).expect("f32"));
        }
    });
}

#[divan::bench]
fn packed_repeated_float(bencher: divan::Bencher) {
    let columns = columns();
    bencher.bench_local(|| {
        let mut encoded = Vec::new();
        for (shape, data) in &columns {
            PackedTensor { shape: shape.clone(), data: data.clone() }
                .encode_length_delimited(&mut encoded)
                .expect("fits");
        }
        let mut cursor = encoded.as_slice();
        while !cursor.is_empty() {
            divan::black_box(PackedTensor::decode_length_delimited(&mut cursor).expect("decodes"));
        }
    });
}
