//! The hardline.v1 protocol: messages and the `EnvService` client and server, generated from
//! `proto/hardline/v1/env.proto` (read that file for what every field means).

// Generated from the .proto, whose comments are prose, not rustdoc markup.
#[allow(
    clippy::all,
    rustdoc::invalid_html_tags,
    rustdoc::bare_urls,
    rustdoc::broken_intra_doc_links
)]
pub mod v1 {
    tonic::include_proto!("hardline.v1");

    /// The encoded `FileDescriptorSet` of the protocol, for gRPC reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        tonic::include_file_descriptor_set!("hardline_v1_descriptor");
}

/// The protocol version this build speaks.
pub const PROTOCOL_VERSION: &str = "1.4";

/// Float32 tensors to and from their wire form.
pub mod tensor {
    use super::v1::Tensor;
    use bytes::Bytes;

    /// Packs `values` (row-major, of `shape`) as little-endian float32.
    pub fn encode(shape: &[usize], values: &[f32]) -> Tensor {
        debug_assert_eq!(shape.iter().product::<usize>(), values.len());
        let mut data = Vec::with_capacity(values.len() * 4);
        for v in values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        Tensor {
            shape: shape.iter().map(|&d| d as u32).collect(),
            data: Bytes::from(data),
        }
    }

    /// The elements of a tensor, checked against its shape.
    pub fn decode(t: &Tensor) -> Result<Vec<f32>, String> {
        let mut out = Vec::new();
        decode_into(t, &mut out)?;
        Ok(out)
    }

    /// Like [`decode`], into a reused buffer.
    pub fn decode_into(t: &Tensor, out: &mut Vec<f32>) -> Result<(), String> {
        let elements: u64 = t.shape.iter().map(|&d| d as u64).product();
        if t.data.len() as u64 != elements * 4 {
            return Err(format!(
                "tensor of shape {:?} needs {} bytes of float32, got {}",
                t.shape,
                elements * 4,
                t.data.len()
            ));
        }
        out.clear();
        out.extend(
            t.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        );
        Ok(())
    }
}
