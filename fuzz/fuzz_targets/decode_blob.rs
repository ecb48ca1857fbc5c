//! libFuzzer target for the controller blob: `Blob::decode`, then, for every accepted
//! blob, `RuntimeController::from_blob` and one control step.
//!
//! The first input byte is a mode, the rest the blob:
//! - bit 0 set: the last 4 bytes are replaced by the correct CRC-32, so that mutations
//!   reach the header and payload checks behind the checksum (a random CRC is right with
//!   probability 2⁻³²); clear: the bytes as given (the checksum itself is fuzzed);
//! - bit 1: the Newton solve instead of the gradient iteration;
//! - bits 2–3: the state's scale (1, 1e3, 1e30, or a NaN coordinate).
//!
//! f16 and int8 blobs are loaded through their dequantized weights (`Blob::weight_iter`),
//! as `firmware-sim` loads them.
//!
//! For every accepted blob it asserts what the CI test `controller-core/tests/fuzz_blobs.rs`
//! asserts: a work bound exists (`limits::work_bound`, what `firmware-sim inspect`
//! prints), the step's iterations and halvings are within it, and the step returns a
//! finite control or an error. A panic, an abort, a hang (libFuzzer's `-timeout`) or an
//! allocation above `-rss_limit_mb` is a finding.
#![no_main]

use controller_core::blob::{crc32, AlignedBytes, Blob, ElementType};
use controller_core::controller::RuntimeController;
use controller_core::fixed_point::Method;
use controller_core::limits::work_bound;
use controller_core::ProblemModel;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&mode, blob)) = data.split_first() else {
        return;
    };
    let mut bytes = blob.to_vec();
    if mode & 1 == 1 && bytes.len() >= 4 {
        let body = bytes.len() - 4;
        let crc = crc32(&bytes[..body]);
        bytes[body..].copy_from_slice(&crc.to_le_bytes());
    }
    let bytes = AlignedBytes::new(&bytes);
    let Ok(decoded) = Blob::decode(bytes.as_bytes()) else {
        return;
    };
    let bound = work_bound(decoded.header()).expect("an accepted header has a work bound");
    // f16 and int8 payloads load as the host tools load them: dequantized to f32.
    let weights: Vec<f32>;
    let loaded = if decoded.element() == ElementType::F32Le {
        RuntimeController::<f32, ProblemModel<f32>>::from_blob(bytes.as_bytes())
    } else {
        weights = decoded.weight_iter().collect();
        RuntimeController::from_parts(decoded.header().clone(), &weights)
    };
    let Ok(mut c) = loaded else {
        return;
    };
    if mode & 2 == 2 {
        c.set_method(Method::Newton);
    }
    let n = c.state_dim();
    let (scale, nan) = match (mode >> 2) & 3 {
        0 => (1.0f32, false),
        1 => (1e3, false),
        2 => (1e30, false),
        _ => (1.0, true),
    };
    // A deterministic state from the blob's bytes.
    let mut z: Vec<f32> = (0..n)
        .map(|i| {
            let b = blob.get(i % blob.len().max(1)).copied().unwrap_or(0);
            scale * (f32::from(b) / 127.5 - 1.0)
        })
        .collect();
    if nan {
        if let Some(z0) = z.first_mut() {
            *z0 = f32::NAN;
        }
    }
    let mut u = vec![0.0f32; c.control_dim()];
    let mut scratch = vec![0.0f32; c.scratch_len()];
    if let Ok(r) = c.control(0.5, &z, &mut u, &mut scratch) {
        assert!(
            u.iter().all(|x| x.is_finite()),
            "non-finite control {u:?} ({r:?})"
        );
        assert!(r.iterations <= bound.max_iterations, "{r:?} vs {bound:?}");
        assert!(r.halvings <= bound.max_halvings, "{r:?} vs {bound:?}");
    }
});
