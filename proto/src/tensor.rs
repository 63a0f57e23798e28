//! Dense row-major f32 tensors in a protobuf [`Tensor`]: a shape and
//! little-endian bytes. Bytes rather than `repeated float` because they decode
//! with one copy and no per-element varint work (see `docs/BENCHMARKS.md`).

use bytes::Bytes;

use crate::pb::Tensor;

/// A tensor whose byte length disagrees with its shape.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tensor `{name}`: shape {shape:?} needs {expected} bytes, got {actual}")]
pub struct TensorError {
    /// Which tensor.
    pub name: String,
    /// Its declared shape.
    pub shape: Vec<u32>,
    /// Bytes the shape needs.
    pub expected: usize,
    /// Bytes present.
    pub actual: usize,
}

/// Packs `values` with `shape` (row-major).
pub fn from_f32(shape: &[u32], values: &[f32]) -> Tensor {
    debug_assert_eq!(shape.iter().map(|&d| d as usize).product::<usize>(), values.len());
    Tensor { shape: shape.to_vec(), data: Bytes::from(le_bytes(values)) }
}

/// Unpacks a tensor, checking that its bytes match its shape.
pub fn to_f32(name: &str, tensor: &Tensor) -> Result<Vec<f32>, TensorError> {
    let elements: usize = tensor.shape.iter().map(|&d| d as usize).product();
    let expected = elements * 4;
    if tensor.data.len() != expected {
        return Err(TensorError {
            name: name.into(),
            shape: tensor.shape.clone(),
            expected,
            actual: tensor.data.len(),
        });
    }
    Ok(from_le_bytes(&tensor.data))
}

// On little-endian machines the wire format is the in-memory format: one copy.
#[cfg(target_endian = "little")]
fn le_bytes(values: &[f32]) -> Vec<u8> {
    bytemuck::cast_slice(values).to_vec()
}

#[cfg(target_endian = "little")]
fn from_le_bytes(data: &[u8]) -> Vec<f32> {
    // Copies into an aligned buffer; the received bytes may be unaligned.
    let mut out = vec![0f32; data.len() / 4];
    bytemuck::cast_slice_mut::<f32, u8>(&mut out).copy_from_slice(data);
    out
}

#[cfg(target_endian = "big")]
fn le_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

#[cfg(target_endian = "big")]
fn from_le_bytes(data: &[u8]) -> Vec<f32> {
    data.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_shape_check() {
        let t = from_f32(&[2, 3], &[1.0, -2.0, 3.5, f32::MIN_POSITIVE, 0.0, 9.0]);
        assert_eq!(t.data.len(), 24);
        assert_eq!(to_f32("x", &t).unwrap(), vec![1.0, -2.0, 3.5, f32::MIN_POSITIVE, 0.0, 9.0]);
        let bad = Tensor { shape: vec![2, 2], data: t.data.clone() };
        assert_eq!(to_f32("x", &bad).unwrap_err().expected, 16);
    }
}
