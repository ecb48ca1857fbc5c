//! The weight blob: round trips, the documented layout, and one concrete malformed input
//! for every `BlobError` variant.

mod common;

use common::{assemble, fix_crc, header_for, random_params, recrc, to_f32};
use controller_core::blob::{
    crc32, encode, AlignedBytes, Blob, BlobError, BlobHeader, ControlBound, GradientMode, MAGIC,
    MIN_BLOB_LEN,
};
use controller_core::controller::Controller;
use controller_core::record::Name;
use controller_core::{Bicycles, FixedPointSettings, NetworkShape, ProblemModel, Quadrotor};

type SmallQuad<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>;
/// Three bicycles have the same n + 1 = 13 as the quadrotor, so the same network shape.
type SmallBikes<'a> = Controller<'a, f32, Bicycles<f32>, 12, 6, 13, 8, 3, 4>;
/// Any problem kind with n = 12, m = 6.
type AnyN12M6<'a> = Controller<'a, f32, ProblemModel<f32>, 12, 6, 13, 8, 3, 4>;

fn quad_header() -> BlobHeader {
    header_for(
        ProblemModel::Quadrotor(Quadrotor::default()),
        8,
        3,
        4,
        FixedPointSettings::quadrotor(),
    )
}

fn bikes_header() -> BlobHeader {
    header_for(
        ProblemModel::Bicycles(Bicycles::new(3)),
        8,
        3,
        4,
        FixedPointSettings::bicycles(),
    )
}

fn weights(h: &BlobHeader) -> Vec<f32> {
    to_f32(&random_params(&h.network, 5, 1.0))
}

fn quad_blob() -> Vec<u8> {
    let h = quad_header();
    encode(&h, &weights(&h)).unwrap()
}

/// The error of decoding `bytes` and reading its problem record as a built-in problem
/// (what the tools accept: `Blob::decode` checks the structure, `Blob::problem` the
/// record against its problem type).
fn decode_err(bytes: &[u8]) -> BlobError {
    match Blob::decode(bytes) {
        Err(e) => e,
        Ok(blob) => blob.problem::<ProblemModel<f64>>().unwrap_err(),
    }
}

#[test]
fn round_trip_keeps_header_and_weights() {
    for h in [quad_header(), bikes_header()] {
        let w = weights(&h);
        let bytes = AlignedBytes::from(encode(&h, &w).unwrap());
        assert_eq!(bytes.len() % 4, 0);
        let blob = Blob::decode(&bytes).unwrap();
        assert_eq!(blob.header(), &h);
        assert_eq!(blob.payload_offset() % 4, 0);
        assert_eq!(blob.payload_offset() + 4 * w.len() + 4, bytes.len());
        // Zero copy: the weights are the payload bytes themselves.
        let in_place = blob.weights().unwrap();
        assert_eq!(in_place, &w[..]);
        assert_eq!(
            in_place.as_ptr() as usize,
            bytes.as_ptr() as usize + blob.payload_offset()
        );
        assert!(blob.weight_iter().eq(w.iter().copied()));
    }
}

#[test]
fn layout_is_the_documented_one() {
    let h = bikes_header();
    let w = weights(&h);
    let bytes = encode(&h, &w).unwrap();
    assert_eq!(&bytes[..4], b"JFBC");
    assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), 2);
    let header = postcard::to_allocvec(&h).unwrap();
    assert_eq!(&bytes[6..6 + header.len()], &header[..]);
    let offset = (6 + header.len()).div_ceil(4) * 4;
    assert!(bytes[6 + header.len()..offset].iter().all(|&b| b == 0));
    for (i, x) in w.iter().enumerate() {
        assert_eq!(&bytes[offset + 4 * i..offset + 4 * i + 4], &x.to_le_bytes());
    }
    let end = bytes.len() - 4;
    assert_eq!(end, offset + 4 * w.len());
    assert_eq!(
        u32::from_le_bytes(bytes[end..].try_into().unwrap()),
        crc32(&bytes[..end])
    );
    // The header starts with the problem record: id 1, the name "bicycles", then 12
    // constants in name order, the first `accel_max` = 2.0, the second `count` = 3.0.
    assert_eq!(&bytes[6..17], b"\x01\x08bicycles\x0c");
    assert_eq!(&bytes[17..27], b"\x09accel_max");
    assert_eq!(&bytes[27..35], &2.0f64.to_le_bytes());
    assert_eq!(&bytes[35..41], b"\x05count");
    assert_eq!(&bytes[41..49], &3.0f64.to_le_bytes());
    // The bicycles' bound pattern is (δ, a).
    assert_eq!(
        h.bounds.as_slice(),
        &[
            ControlBound {
                lower: Some(-0.5),
                upper: Some(0.5)
            },
            ControlBound {
                lower: Some(-2.0),
                upper: Some(2.0)
            }
        ]
    );
    // The quadrotor's four unbounded controls repeat with period 1.
    assert_eq!(quad_header().bounds.len(), 1);
    assert!(quad_header()
        .bounds
        .iter()
        .all(|b| b.lower.is_none() && b.upper.is_none()));
}

#[test]
fn crc_is_zlibs() {
    // zlib.crc32(b"The quick brown fox jumps over the lazy dog") == 0x414FA339
    assert_eq!(
        crc32(b"The quick brown fox jumps over the lazy dog"),
        0x414F_A339
    );
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
}

#[test]
fn every_gradient_mode_round_trips() {
    for mode in [
        GradientMode::Jfb,
        GradientMode::Implicit,
        GradientMode::Unrolled { k: 300 },
    ] {
        let mut h = quad_header();
        h.provenance.mode = mode;
        h.provenance.seed = u64::MAX;
        let bytes = AlignedBytes::from(encode(&h, &weights(&h)).unwrap());
        assert_eq!(Blob::decode(&bytes).unwrap().header().provenance.mode, mode);
    }
}

// ---------------------------------------------------------------------------------------
// One malformed input per error variant.
// ---------------------------------------------------------------------------------------

#[test]
fn truncated() {
    let good = quad_blob();
    // Shorter than the fixed parts.
    for len in [0, 3, 5, MIN_BLOB_LEN - 1] {
        let mut b = good[..len].to_vec();
        if len >= 6 {
            b[4..6].copy_from_slice(&1u16.to_le_bytes());
        }
        assert!(
            matches!(decode_err(&b), BlobError::Truncated { needed: MIN_BLOB_LEN, found } if found == len),
            "{len}"
        );
    }
    // A file cut short: the header declares more bytes than there are.
    let cut = &good[..good.len() - 100];
    assert_eq!(
        decode_err(cut),
        BlobError::Truncated {
            needed: good.len(),
            found: good.len() - 100
        }
    );
    // Even with a valid CRC over the shorter content.
    let cut = recrc(good[..good.len() - 100].to_vec());
    assert_eq!(
        decode_err(&cut),
        BlobError::Truncated {
            needed: good.len(),
            found: good.len() - 96
        }
    );
}

#[test]
fn bad_magic() {
    let mut b = quad_blob();
    b[3] = b'D';
    assert_eq!(decode_err(&b), BlobError::BadMagic { found: *b"JFBD" });
    assert!(matches!(
        decode_err(b"PK\x03\x04 zip file"),
        BlobError::BadMagic { .. }
    ));
}

#[test]
fn unsupported_version() {
    for version in [0u16, 3, u16::MAX] {
        let mut b = quad_blob();
        b[4..6].copy_from_slice(&version.to_le_bytes());
        let b = fix_crc(b);
        assert_eq!(
            decode_err(&b),
            BlobError::UnsupportedVersion { found: version }
        );
    }
}

#[test]
fn checksum_mismatch() {
    let good = quad_blob();
    let blob = Blob::decode(&good).unwrap();
    let stored = u32::from_le_bytes(good[good.len() - 4..].try_into().unwrap());
    // A flipped bit in a weight, in the header, in the CRC itself.
    for pos in [blob.payload_offset() + 17, 9, good.len() - 1] {
        let mut b = good.clone();
        b[pos] ^= 0x10;
        match decode_err(&b) {
            BlobError::ChecksumMismatch {
                stored: s,
                computed,
            } => {
                assert_ne!(s, computed);
                if pos < good.len() - 4 {
                    assert_eq!(s, stored);
                }
            }
            e => panic!("flip at {pos}: {e:?}"),
        }
    }
}

#[test]
fn header_undecodable() {
    let good = quad_blob();
    // A problem name of 40 bytes (at most 32), and one with a byte outside the name
    // alphabet.
    let mut b = good.clone();
    assert_eq!(b[7], 9, "the length of \"quadrotor\"");
    b[7] = 40;
    assert_eq!(decode_err(&fix_crc(b)), BlobError::HeaderUndecodable);
    let mut b = good.clone();
    b[8] = b' ';
    assert_eq!(decode_err(&fix_crc(b)), BlobError::HeaderUndecodable);
    // An unknown problem id (7) decodes, and is refused by name when it is read.
    let mut b = good.clone();
    b[6] = 7;
    let e = decode_err(&fix_crc(b));
    assert_eq!(
        e,
        BlobError::UnknownProblem {
            id: 7,
            name: Name::new("quadrotor").unwrap()
        }
    );
    let text = e.to_string();
    assert!(
        text.contains("id 7") && text.contains("quadrotor") && text.contains("bicycles (id 1)"),
        "{text}"
    );
    // A varint that never ends, then the CRC.
    let mut b = b"JFBC\x01\x00".to_vec();
    b.extend([0xFF; 12]);
    assert_eq!(decode_err(&recrc(b)), BlobError::HeaderUndecodable);
    // Nothing at all between version and CRC.
    assert_eq!(
        decode_err(&recrc(b"JFBC\x01\x00".to_vec())),
        BlobError::HeaderUndecodable
    );
}

#[test]
fn invalid_padding() {
    // Choose a seed whose varint length leaves padding after the header.
    let mut h = quad_header();
    let (seed, pad) = (0..8u32)
        .map(|k| 1u64 << (7 * k))
        .find_map(|seed| {
            h.provenance.seed = seed;
            let len = 6 + postcard::to_allocvec(&h).unwrap().len();
            (!len.is_multiple_of(4)).then_some((seed, len))
        })
        .unwrap();
    h.provenance.seed = seed;
    let mut b = encode(&h, &weights(&h)).unwrap();
    assert!(Blob::decode(&b).is_ok());
    b[pad] = 0xAA;
    assert_eq!(decode_err(&fix_crc(b)), BlobError::InvalidPadding);
}

#[test]
fn invalid_header() {
    let base = quad_header();
    let w = weights(&base);
    type Edit = Box<dyn Fn(&mut BlobHeader)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("step size 0", Box::new(|h| h.solver.step_size = 0.0)),
        ("negative tol", Box::new(|h| h.solver.tol = -1.0)),
        ("NaN step", Box::new(|h| h.solver.step_size = f64::NAN)),
        ("width 0", Box::new(|h| h.network.width = 0)),
        (
            "NaN mass",
            Box::new(|h| assert!(h.problem.constants.set("mass", f64::NAN))),
        ),
        (
            "zero horizon",
            Box::new(|h| assert!(h.problem.constants.set("horizon", 0.0))),
        ),
        (
            "infinite target",
            Box::new(|h| assert!(h.problem.constants.set("target_3", f64::INFINITY))),
        ),
        (
            "NaN final loss",
            Box::new(|h| h.provenance.final_loss = f64::NAN),
        ),
        ("wrong bounds", Box::new(|h| h.bounds[0].upper = Some(1.0))),
    ];
    for (what, edit) in cases {
        let mut h = base.clone();
        edit(&mut h);
        let e = decode_err(&assemble(&h, &w));
        assert!(
            matches!(
                e,
                BlobError::InvalidHeader { .. } | BlobError::Limit(_) | BlobError::Constant(_)
            ),
            "{what}: {e}"
        );
        // The writer refuses what it can check without the problem type (a constant's
        // domain needs the type: `BlobHeader::new` checks it).
        let structural = !matches!(what, "zero horizon" | "wrong bounds");
        if structural {
            assert!(encode(&h, &w).is_err(), "{what}");
        }
    }
    // Bicycle constants out of their domain, each named with its domain.
    let bikes = bikes_header();
    let wb = weights(&bikes);
    for (name, value) in [
        ("steer_max", 1.6),
        ("wheelbase", -0.5),
        ("interaction_radius", 0.0),
        ("steps", 0.0),
        ("count", 2.5),
    ] {
        let mut h = bikes.clone();
        assert!(h.problem.constants.set(name, value));
        let e = decode_err(&assemble(&h, &wb));
        let BlobError::Constant(c) = e else {
            panic!("{name} = {value}: {e}")
        };
        assert_eq!(c.constant.as_str(), name);
        let text = e.to_string();
        assert!(text.contains(&format!("`{name}`")), "{text}");
        assert!(
            text.contains("domain") || text.contains("whole number"),
            "{text}"
        );
    }
}

#[test]
fn payload_length() {
    // The header declares one weight more than the shape has (and the payload has it).
    let mut h = quad_header();
    let expected = h.payload.len as usize;
    h.payload.len += 1;
    let mut w = weights(&quad_header());
    w.push(0.0);
    assert_eq!(
        decode_err(&assemble(&h, &w)),
        BlobError::PayloadLength {
            expected,
            found: expected + 1
        }
    );
    // Encoding with the wrong number of weights.
    let h = quad_header();
    assert!(matches!(
        encode(&h, &w),
        Err(BlobError::PayloadLength { .. })
    ));
}

#[test]
fn trailing_bytes() {
    let good = quad_blob();
    // Junk after a complete blob (e.g. flash padding).
    let mut b = good.clone();
    b.extend([0xFF; 8]);
    assert_eq!(
        decode_err(&b),
        BlobError::TrailingBytes {
            expected: good.len(),
            found: good.len() + 8
        }
    );
    // Extra bytes covered by a valid CRC.
    let mut body = good[..good.len() - 4].to_vec();
    body.extend([0; 4]);
    assert_eq!(
        decode_err(&recrc(body)),
        BlobError::TrailingBytes {
            expected: good.len(),
            found: good.len() + 4
        }
    );
}

#[test]
fn dimension_mismatch() {
    // Header n disagrees with its problem (the network agrees with the header's n).
    let mut h = quad_header();
    h.state_dim = 13;
    h.network.input_dim = 14;
    h.payload.len = h.network.param_count().unwrap() as u32;
    let w = weights(&h);
    assert!(matches!(
        decode_err(&assemble(&h, &w)),
        BlobError::DimensionMismatch {
            expected: 12,
            found: 13,
            ..
        }
    ));
    // Network input dimension ≠ n + 1.
    let mut h = quad_header();
    h.network.input_dim = 14;
    h.payload.len = h.network.param_count().unwrap() as u32;
    let w = to_f32(&random_params(&h.network, 1, 1.0));
    assert!(matches!(
        decode_err(&assemble(&h, &w)),
        BlobError::DimensionMismatch {
            expected: 13,
            found: 14,
            ..
        }
    ));
    // A quadrotor blob (m = 4) in a controller compiled for n = 12, m = 6.
    let bytes = AlignedBytes::from(quad_blob());
    assert!(matches!(
        AnyN12M6::from_blob(&bytes).unwrap_err(),
        BlobError::DimensionMismatch {
            expected: 6,
            found: 4,
            ..
        }
    ));
}

#[test]
fn problem_mismatch() {
    let bytes = AlignedBytes::from(quad_blob());
    assert_eq!(
        SmallBikes::from_blob(&bytes).unwrap_err(),
        BlobError::ProblemMismatch {
            expected: Name::new("bicycles").unwrap(),
            expected_id: 1,
            found: Name::new("quadrotor").unwrap(),
            found_id: 0,
        }
    );
    let h = bikes_header();
    let bikes = AlignedBytes::from(encode(&h, &weights(&h)).unwrap());
    assert_eq!(
        SmallQuad::from_blob(&bikes).unwrap_err(),
        BlobError::ProblemMismatch {
            expected: Name::new("quadrotor").unwrap(),
            expected_id: 0,
            found: Name::new("bicycles").unwrap(),
            found_id: 1,
        }
    );
    assert!(SmallBikes::from_blob(&bikes).is_ok());
}

#[test]
fn shape_mismatch() {
    let bytes = AlignedBytes::from(quad_blob());
    match controller_core::QuadrotorController::from_blob(&bytes).unwrap_err() {
        BlobError::ShapeMismatch { compiled, blob } => {
            assert_eq!(compiled, NetworkShape::paper(12));
            assert_eq!(blob.width, 8);
        }
        e => panic!("{e:?}"),
    }
}

#[test]
fn non_finite_weight() {
    let h = quad_header();
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let mut w = weights(&h);
        w[123] = bad;
        assert_eq!(
            decode_err(&assemble(&h, &w)),
            BlobError::NonFiniteWeight { index: 123 }
        );
        assert_eq!(
            encode(&h, &w),
            Err(BlobError::NonFiniteWeight { index: 123 })
        );
    }
    // from_parts with f64 parameters.
    let mut p = random_params(&h.network, 5, 1.0);
    p[7] = f64::NAN;
    assert_eq!(
        Controller::<f64, Quadrotor<f64>, 12, 4, 13, 8, 3, 4>::from_parts(h.clone(), &p)
            .unwrap_err(),
        BlobError::NonFiniteWeight { index: 7 }
    );
    // Parameters of the wrong length for from_parts.
    assert!(matches!(
        Controller::<f64, Quadrotor<f64>, 12, 4, 13, 8, 3, 4>::from_parts(h, &p[1..]).unwrap_err(),
        BlobError::PayloadLength { .. }
    ));
}

#[test]
fn misaligned() {
    let good = quad_blob();
    // Copy the blob one byte past an aligned address.
    let mut buf = AlignedBytes::from(
        std::iter::once(0u8)
            .chain(good.iter().copied())
            .collect::<Vec<u8>>(),
    );
    let shifted = &buf[1..];
    assert_eq!(shifted.as_ptr() as usize % 4, 1);
    // It decodes (and reads by value) fine, but cannot be borrowed as &[f32].
    let blob = Blob::decode(shifted).unwrap();
    assert_eq!(blob.weight_iter().len(), quad_header().payload.len as usize);
    assert!(matches!(blob.weights(), Err(BlobError::Misaligned { address }) if address % 4 == 1));
    assert!(matches!(
        SmallQuad::from_blob(shifted).unwrap_err(),
        BlobError::Misaligned { .. }
    ));
    buf = AlignedBytes::from(good);
    assert!(SmallQuad::from_blob(&buf).is_ok());
}

#[test]
fn invalid_compiled_shape() {
    let bytes = AlignedBytes::from(quad_blob());
    // D must be N + 1.
    assert_eq!(
        Controller::<f32, Quadrotor<f32>, 12, 4, 14, 8, 3, 4>::from_blob(&bytes).unwrap_err(),
        BlobError::InvalidCompiledShape
    );
    // Width 0.
    assert_eq!(
        Controller::<f32, Quadrotor<f32>, 12, 4, 13, 0, 3, 4>::from_blob(&bytes).unwrap_err(),
        BlobError::InvalidCompiledShape
    );
}

/// Issue 11, defect 6: a mass of 1e300 was valid to the decoder (and `inspect`) but
/// overflowed f32 in the controller; α = 1e-300 likewise. The limits refuse both when
/// the blob is decoded, naming the quantity.
#[test]
fn constants_that_overflow_f32_are_rejected_by_the_decoder() {
    let mut h = quad_header();
    assert!(h.problem.constants.set("mass", 1e300));
    let bytes = AlignedBytes::from(assemble(&h, &weights(&h)));
    let e = decode_err(&bytes);
    assert!(matches!(e, BlobError::Constant(_)), "{e}");
    assert!(e.to_string().contains("positive problem constant"), "{e}");
    assert!(e.to_string().contains("`mass`"), "{e}");
    assert!(matches!(
        SmallQuad::from_blob(&bytes).unwrap_err(),
        BlobError::Constant(_)
    ));
    let mut h = quad_header();
    h.solver.step_size = 1e-300;
    let bytes = AlignedBytes::from(assemble(&h, &weights(&h)));
    let e = SmallQuad::from_blob(&bytes).unwrap_err();
    assert!(e.to_string().contains("step size"), "{e}");
}

/// Issue 11, defects 1 and 2: headers with a valid CRC whose values would make one
/// control step unbounded (tol = 0 with max_iter = 2³²−1, 2³² halvings), a simulation
/// unbounded (nt = 10⁹, 20,000 bicycles) or a control dishonest (α = 1e-30, tol = 1e30)
/// are refused by the decoder; every accepted header has a finite work bound.
#[test]
fn hostile_but_checksummed_headers_are_refused() {
    use controller_core::limits::work_bound;
    type Edit = Box<dyn Fn(&mut BlobHeader)>;
    let cases: Vec<(&str, Edit)> = vec![
        (
            "tol 0, max_iter 2^32-1",
            Box::new(|h| {
                h.solver.tol = 0.0;
                h.solver.max_iter = u32::MAX;
            }),
        ),
        ("halvings", Box::new(|h| h.solver.max_halvings = u32::MAX)),
        ("alpha 1e-30", Box::new(|h| h.solver.step_size = 1e-30)),
        ("tol 1e30", Box::new(|h| h.solver.tol = 1e30)),
        (
            "nt 1e9",
            Box::new(|h| assert!(h.problem.constants.set("steps", 1e9))),
        ),
        (
            "gravity 1e30",
            Box::new(|h| assert!(h.problem.constants.set("gravity", 1e30))),
        ),
    ];
    let base = quad_header();
    assert!(work_bound(&base).is_some());
    for (what, edit) in cases {
        let mut h = base.clone();
        edit(&mut h);
        let e = decode_err(&assemble(&h, &weights(&h)));
        assert!(
            matches!(e, BlobError::Limit(_) | BlobError::Constant(_)),
            "{what}: {e}"
        );
    }
    // 20,000 bicycles: refused for N (n = 80,000 is beyond the state limit as well).
    let mut h = base.clone();
    h.problem = ProblemModel::Bicycles(Bicycles::<f64>::new(1))
        .to_record()
        .unwrap();
    assert!(h.problem.constants.set("count", 20_000.0));
    h.state_dim = 80_000;
    assert!(matches!(h.validate(), Err(BlobError::Limit(_))));
    assert!(matches!(
        ProblemModel::<f64>::from_record(&h.problem),
        Err(controller_core::record::RecordError::Constant(_))
    ));
}

#[test]
fn errors_display() {
    let e = BlobError::ChecksumMismatch {
        stored: 1,
        computed: 2,
    };
    assert!(e.to_string().contains("checksum"));
    assert_eq!(MAGIC, *b"JFBC");
}

#[test]
fn include_blob_aligns() {
    // At compile time: the storage type's alignment (the macro also asserts it on its
    // static, so a macro that stored a plain byte array would not compile).
    const {
        assert!(
            core::mem::align_of::<controller_core::blob::AlignedBlob<3>>()
                >= controller_core::blob::PAYLOAD_ALIGN
        )
    };
    static BLOB: &[u8] = controller_core::include_blob!("../../tests/fixtures/quadrotor_w8.blob");
    // Odd-length blobs next to each other: without the alignment some would start at an
    // odd address.
    static ODD: [&[u8]; 3] = [
        controller_core::include_blob!("../../tests/fixtures/tiny_bicycle.weights.json"),
        controller_core::include_blob!("../../tests/fixtures/tiny_bicycle.blob"),
        controller_core::include_blob!("../../tests/fixtures/quadrotor_w8.weights.json"),
    ];
    for b in ODD {
        assert_eq!(b.as_ptr() as usize % 4, 0);
    }
    assert_eq!(BLOB.as_ptr() as usize % 4, 0);
    let c = SmallQuad::from_blob(BLOB).unwrap();
    assert_eq!(
        c.params().as_ptr() as usize,
        BLOB.as_ptr() as usize + Blob::decode(BLOB).unwrap().payload_offset()
    );
}

/// The fixed parts are 10 bytes (magic 4, version 2, CRC 4; docs/blob-format.md), and a
/// string of 6 to 9 bytes with the right magic and version is `Truncated`, not a
/// checksum error (cargo-mutants: MIN_BLOB_LEN = 6 − 4 survived, since `truncated`
/// compares with the constant itself).
#[test]
fn the_fixed_parts_are_ten_bytes() {
    assert_eq!(MIN_BLOB_LEN, 10);
    let good = quad_blob();
    for len in 6..10 {
        let b = &good[..len];
        assert!(
            matches!(decode_err(b), BlobError::Truncated { needed: 10, found } if found == len),
            "{len}: {:?}",
            decode_err(b)
        );
    }
}

/// The gradient mode as `firmware-sim inspect` prints it (cargo-mutants: a Display that
/// wrote nothing survived).
#[test]
fn gradient_modes_display_their_names() {
    let shown = [
        GradientMode::Jfb,
        GradientMode::Implicit,
        GradientMode::Unrolled { k: 5 },
        GradientMode::JfbDiagonal,
        GradientMode::JfbSteps { k: 3 },
    ]
    .map(|m| m.to_string());
    assert_eq!(
        shown,
        ["jfb", "implicit", "unrolled(k=5)", "jfb-diag", "jfb-k(k=3)"]
    );
}

/// Issue 25, item 8: the decoder accepted int8 blobs that no tool could load (a row
/// scale whose product with the row's largest |q| overflows f32) and the value −128,
/// which the format excludes. Both are refused now; a scale that stays finite with
/// every q of its row is accepted, and its weights are finite.
#[test]
fn item_8_int8_rows_that_overflow_and_minus_128_are_refused() {
    let h = quad_header().with_element(controller_core::blob::ElementType::I8RowScaled);
    let w = weights(&h);
    let good = encode(&h, &w).unwrap();
    let offset = Blob::decode(&good).unwrap().payload_offset();
    let rows = h.network.width; // K0 is W × d: W scales, then W·d bytes.
    let d = h.network.input_dim;
    let q0 = offset + 4 * rows; // the first q of row 0
    let q_max = good[q0..q0 + d]
        .iter()
        .map(|&b| (b as i8).unsigned_abs())
        .max()
        .unwrap();
    assert_eq!(q_max, 127, "the writer scales each row to ±127");
    let patched = |edit: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.clone();
        edit(&mut b);
        fix_crc(b)
    };
    // −128 anywhere in a row.
    let b = patched(&|b| b[q0 + 3] = 0x80);
    assert_eq!(decode_err(&b), BlobError::QuantizedOutOfRange { index: 3 });
    // A scale of 3e36 with a q of 127: 3.8e38 overflows f32.
    let b = patched(&|b| b[offset..offset + 4].copy_from_slice(&3e36f32.to_le_bytes()));
    assert!(matches!(
        decode_err(&b),
        BlobError::NonFiniteWeight { index } if index < d
    ));
    let b = patched(&|b| b[offset..offset + 4].copy_from_slice(&1e38f32.to_le_bytes()));
    assert!(matches!(decode_err(&b), BlobError::NonFiniteWeight { .. }));
    // 2e36 · 127 = 2.5e38 is finite: accepted, and every weight the tools compute is.
    let b = patched(&|b| b[offset..offset + 4].copy_from_slice(&2e36f32.to_le_bytes()));
    let blob = Blob::decode(&b).unwrap();
    assert!(blob.weight_iter().all(f32::is_finite));
}

/// Issue 25, item 17: the work bound was per control step only. A header with
/// nt = 10⁵, tol 0, max_iter = 10⁵ and 30 halvings passes every per-field limit but asks
/// for minutes per simulated state; reading it into its problem refuses it, naming the
/// closed-loop run, while the preset's run stays far inside the limit.
#[test]
fn item_17_a_whole_run_beyond_the_work_limit_is_refused() {
    use controller_core::limits::{check_run, work_bound, RUN_UNITS};
    let mut h = quad_header();
    let preset = work_bound(&h).unwrap();
    let units = check_run(&preset, 250).unwrap();
    assert!(units as f64 * 100.0 < RUN_UNITS.max, "{units}");
    h.solver.tol = 0.0;
    h.solver.max_iter = 100_000;
    h.solver.max_halvings = 30;
    assert!(h.problem.constants.set("steps", 100_000.0));
    assert!(h.validate().is_ok(), "every field is within its own limit");
    let e = decode_err(&assemble(&h, &weights(&h)));
    assert!(matches!(e, BlobError::Limit(_)), "{e}");
    assert!(e.to_string().contains("closed-loop run"), "{e}");
    // The same solver with the preset's nt = 250 is accepted.
    assert!(h.problem.constants.set("steps", 250.0));
    assert!(Blob::decode(&assemble(&h, &weights(&h)))
        .unwrap()
        .problem::<ProblemModel<f64>>()
        .is_ok());
}
