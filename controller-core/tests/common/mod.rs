//! Helpers shared by the blob and controller tests.
#![allow(dead_code)]

use controller_core::blob::{crc32, BlobHeader, GradientMode, Provenance};
use controller_core::value_net::Tensor;
use controller_core::{FixedPointSettings, NetworkShape, Problem, ProblemModel};

/// splitmix64: a tiny deterministic generator (no crate, stable forever).
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u2 = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// Xavier-uniform-like parameters for `shape`, each tensor scaled by `scale`.
pub fn random_params(shape: &NetworkShape, seed: u64, scale: f64) -> Vec<f64> {
    let mut rng = SplitMix(seed);
    let mut out = Vec::new();
    for t in shape.tensors().unwrap() {
        let bound = match t.name {
            Tensor::K(_) | Tensor::A => (6.0 / (t.rows + t.cols) as f64).sqrt(),
            Tensor::W => 1.0,
            _ => 0.1,
        };
        for _ in 0..t.len() {
            out.push(scale * bound * rng.uniform());
        }
    }
    out
}

pub fn provenance() -> Provenance {
    Provenance {
        seed: 42,
        epochs: 600,
        mode: GradientMode::Jfb,
        final_loss: 3.5,
    }
}

/// A valid header for `problem` with the given width, depth and rank.
pub fn header_for(
    problem: ProblemModel<f64>,
    width: usize,
    depth: usize,
    rank: usize,
    solver: FixedPointSettings<f64>,
) -> BlobHeader {
    let n = problem.state_dim();
    BlobHeader::new(
        problem,
        NetworkShape {
            input_dim: n + 1,
            width,
            depth,
            rank,
        },
        solver,
        provenance(),
    )
    .unwrap()
}

/// Writes a blob from any header (even an invalid one) and any weights, computing the
/// padding and the CRC like the encoder but checking nothing: for malformed-input tests.
pub fn assemble(header: &BlobHeader, weights: &[f32]) -> Vec<u8> {
    let mut out = b"JFBC".to_vec();
    out.extend_from_slice(&controller_core::blob::FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&postcard::to_allocvec(header).unwrap());
    while !out.len().is_multiple_of(4) {
        out.push(0);
    }
    for w in weights {
        out.extend_from_slice(&w.to_le_bytes());
    }
    recrc(out)
}

/// Appends a correct CRC to `body`.
pub fn recrc(mut body: Vec<u8>) -> Vec<u8> {
    let crc = crc32(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    body
}

/// Replaces the CRC (last 4 bytes) of `blob` with the correct one.
pub fn fix_crc(mut blob: Vec<u8>) -> Vec<u8> {
    blob.truncate(blob.len().saturating_sub(4));
    recrc(blob)
}

pub fn to_f32(p: &[f64]) -> Vec<f32> {
    p.iter().map(|&x| x as f32).collect()
}
