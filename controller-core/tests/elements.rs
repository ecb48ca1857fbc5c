//! The compact payload element types, f16 and row-scaled int8: the layouts as
//! documented, what the decoder refuses, and networks and controllers that read them in
//! place against the f32 ones.

mod common;

use common::{header_for, random_params, recrc, to_f32};
use controller_core::blob::{encode, AlignedBytes, Blob, BlobError, BlobHeader, ElementType};
use controller_core::controller::{Controller, WarmStart};
use controller_core::value_net::{f16, is_matrix, RowScaledI8, ValueNetwork};
use controller_core::{Bicycles, FixedPointSettings, NetworkShape, ProblemModel, Quadrotor};

type Quad<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>;
type QuadF16<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4, &'a [f16]>;
type QuadI8<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4, RowScaledI8<'a>>;
type Net<'a, E> = ValueNetwork<'a, f32, 13, 8, 3, 4, E>;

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

fn weights(h: &BlobHeader, seed: u64) -> Vec<f32> {
    to_f32(&random_params(&h.network, seed, 1.0))
}

fn blob(h: &BlobHeader, element: ElementType, w: &[f32]) -> AlignedBytes {
    AlignedBytes::from(encode(&h.clone().with_element(element), w).unwrap())
}

/// The payload as the encoder must have written it, computed here from the documented
/// layout (not by the code under test).
fn expected_payload(shape: &NetworkShape, element: ElementType, w: &[f32]) -> Vec<u8> {
    let mut out = Vec::new();
    match element {
        ElementType::F32Le => w.iter().for_each(|x| out.extend(x.to_le_bytes())),
        ElementType::F16Le => w
            .iter()
            .for_each(|&x| out.extend(f16::from_f64(f64::from(x)).to_le_bytes())),
        ElementType::I8RowScaled => {
            for t in shape.tensors().unwrap() {
                let v = &w[t.range()];
                if !matches!(
                    t.name,
                    controller_core::value_net::Tensor::K(_)
                        | controller_core::value_net::Tensor::A
                ) {
                    v.iter().for_each(|x| out.extend(x.to_le_bytes()));
                    continue;
                }
                let scales: Vec<f32> = v
                    .chunks(t.cols)
                    .map(|r| r.iter().map(|x| x.abs()).fold(0.0, f32::max) / 127.0)
                    .collect();
                scales.iter().for_each(|s| out.extend(s.to_le_bytes()));
                for (r, s) in v.chunks(t.cols).zip(&scales) {
                    for x in r {
                        let q = if *s > 0.0 { (x / s).round() } else { 0.0 };
                        out.push(q as i8 as u8);
                    }
                }
                while out.len() % 4 != 0 {
                    out.push(0);
                }
            }
        }
    }
    while out.len() % 4 != 0 {
        out.push(0);
    }
    out
}

#[test]
fn payloads_follow_the_documented_layout() {
    for h in [quad_header(), bikes_header()] {
        let w = weights(&h, 3);
        for element in ElementType::ALL {
            let bytes = blob(&h, element, &w);
            let decoded = Blob::decode(&bytes).unwrap();
            assert_eq!(decoded.element(), element);
            assert_eq!(decoded.header(), &h.clone().with_element(element));
            let expected = expected_payload(&h.network, element, &w);
            assert_eq!(decoded.payload_bytes(), &expected[..], "{element}");
            assert_eq!(
                element.payload_bytes(&h.network),
                Some(expected.len()),
                "{element}"
            );
            assert_eq!(bytes.len() % 4, 0);
        }
    }
}

#[test]
fn compact_payloads_are_smaller_by_their_element_size() {
    let shape = NetworkShape::paper(12);
    let p = shape.param_count().unwrap();
    assert_eq!(ElementType::F32Le.payload_bytes(&shape), Some(4 * p));
    assert_eq!(ElementType::F16Le.payload_bytes(&shape), Some(2 * p));
    // int8: one byte per matrix entry, 4 per row scale and per vector entry.
    let (mut matrix, mut rows, mut vector) = (0, 0, 0);
    for t in shape.tensors().unwrap() {
        if is_matrix(&t) {
            matrix += t.len().div_ceil(4) * 4;
            rows += t.rows;
        } else {
            vector += t.len();
        }
    }
    assert_eq!(
        ElementType::I8RowScaled.payload_bytes(&shape),
        Some(matrix + 4 * rows + 4 * vector)
    );
    assert!(matrix + 4 * rows + 4 * vector < 2 * p * 6 / 10);
}

#[test]
fn weight_iter_dequantizes_within_the_element_precision() {
    let h = quad_header();
    let w = weights(&h, 4);
    // f16: round to nearest, a relative error of at most 2⁻¹¹ (normal range).
    let b16 = blob(&h, ElementType::F16Le, &w);
    let d16 = Blob::decode(&b16).unwrap();
    for (a, b) in d16.weight_iter().zip(&w) {
        assert!(
            (a - b).abs() <= b.abs() * 2f32.powi(-11) + 1e-7,
            "{a} vs {b}"
        );
    }
    assert_eq!(
        d16.weights_f16()
            .unwrap()
            .iter()
            .map(|h| h.to_f32())
            .collect::<Vec<_>>(),
        d16.weight_iter().collect::<Vec<_>>()
    );
    // int8: at most half a step, s_i / 2, of the row's scale; vectors exact.
    let b8 = blob(&h, ElementType::I8RowScaled, &w);
    let d8 = Blob::decode(&b8).unwrap();
    let deq: Vec<f32> = d8.weight_iter().collect();
    let mut out = vec![0.0; w.len()];
    d8.weights_i8()
        .unwrap()
        .dequantize(&h.network, &mut out)
        .unwrap();
    assert_eq!(out, deq);
    for t in h.network.tensors().unwrap() {
        let (a, b) = (&deq[t.range()], &w[t.range()]);
        if is_matrix(&t) {
            for (ra, rb) in a.chunks(t.cols).zip(b.chunks(t.cols)) {
                let step = rb.iter().map(|x| x.abs()).fold(0.0, f32::max) / 127.0;
                for (x, y) in ra.iter().zip(rb) {
                    assert!((x - y).abs() <= 0.5 * step * 1.0001, "{x} vs {y}");
                }
            }
        } else {
            assert_eq!(a, b);
        }
    }
}

#[test]
fn an_f16_network_equals_the_f32_network_of_its_values_to_the_bit() {
    // f16 → f32 is exact and the kernels sum in the same order, so reading binary16 in
    // place is the f32 network with the rounded weights, bit for bit.
    let h = quad_header();
    let w = weights(&h, 5);
    let halves: Vec<f16> = w.iter().map(|&x| f16::from_f32(x)).collect();
    let rounded: Vec<f32> = halves.iter().map(|x| x.to_f32()).collect();
    let net16 = Net::<&[f16]>::from_storage(&halves).unwrap();
    let net32 = Net::<&[f32]>::new(&rounded).unwrap();
    let mut rng = common::SplitMix(9);
    for _ in 0..50 {
        let z: Vec<f32> = (0..12).map(|_| rng.uniform() as f32).collect();
        let t = 0.5 * (rng.uniform() as f32 + 1.0);
        let (mut g16, mut g32) = ([0.0f32; 12], [0.0f32; 12]);
        let a = net16.value_gradient(t, &z, &mut g16).unwrap();
        let b = net32.value_gradient(t, &z, &mut g32).unwrap();
        assert_eq!(a, b);
        assert_eq!(g16, g32);
        assert_eq!(net16.value(t, &z).unwrap(), net32.value(t, &z).unwrap());
    }
}

#[test]
fn an_int8_network_matches_the_f32_network_of_its_dequantized_values() {
    // s_i 2^−e Σ q_ij X_j against Σ (s_i q_ij) x_j: the same weights, but the int8
    // products quantize each vector they multiply to int16 with one power of two
    // (|x_j − X_j 2^−e| ≤ max|x| / 32767, docs/embedding.md), so the two agree to about
    // that relative to the largest entries, not to f32 rounding.
    let h = quad_header();
    let w = weights(&h, 6);
    let bytes = blob(&h, ElementType::I8RowScaled, &w);
    let decoded = Blob::decode(&bytes).unwrap();
    let deq: Vec<f32> = decoded.weight_iter().collect();
    let net8 = Net::<RowScaledI8>::from_storage(decoded.weights_i8().unwrap()).unwrap();
    let net32 = Net::<&[f32]>::new(&deq).unwrap();
    let mut rng = common::SplitMix(10);
    let (mut worst_g, mut worst_v) = (0.0f32, 0.0f32);
    for _ in 0..50 {
        let z: Vec<f32> = (0..12).map(|_| rng.uniform() as f32).collect();
        let (mut g8, mut g32) = ([0.0f32; 12], [0.0f32; 12]);
        let a = net8.value_gradient(0.3, &z, &mut g8).unwrap();
        let b = net32.value_gradient(0.3, &z, &mut g32).unwrap();
        let scale = g32.iter().map(|x| x.abs()).fold(1.0, f32::max);
        for (x, y) in g8.iter().zip(&g32) {
            assert!(
                (x - y).abs() <= INT8_ACTIVATION_RELATIVE * scale,
                "{x} vs {y}"
            );
            worst_g = worst_g.max((x - y).abs() / scale);
        }
        let dv = (a.value - b.value).abs() / b.value.abs().max(1.0);
        assert!(
            dv <= INT8_ACTIVATION_RELATIVE,
            "value {} vs {}",
            a.value,
            b.value
        );
        worst_v = worst_v.max(dv);
    }
    println!("int8 against its dequantized f32 twin: gradient {worst_g:.2e}, value {worst_v:.2e} (relative to the largest)");
}

/// The accepted difference, relative to the largest gradient entry (or |φ| ≥ 1),
/// between an int8 network and the f32 network of its dequantized weights: the int16
/// activations of the int8 products are exact to ½ · 2^−e ≤ max|x| / 32767 ≈ 3.1e-5 of
/// each vector's largest entry; through four layers and back it was at most 4.8e-5
/// here (gradient; value 4.4e-5; 50 random points).
const INT8_ACTIVATION_RELATIVE: f32 = 5e-4;

#[test]
fn controllers_read_each_element_type_in_place_and_refuse_the_others() {
    let h = quad_header();
    let w = weights(&h, 7);
    let b32 = blob(&h, ElementType::F32Le, &w);
    let b16 = blob(&h, ElementType::F16Le, &w);
    let b8 = blob(&h, ElementType::I8RowScaled, &w);
    let z = [0.1f32; 12];
    let c32 = Quad::from_blob(&b32).unwrap();
    let c16 = QuadF16::from_blob(&b16).unwrap();
    let c8 = QuadI8::from_blob(&b8).unwrap();
    // In place: the storage points into the blob's bytes.
    let range = b16.as_ptr_range();
    assert!(range.contains(&(c16.params().as_ptr() as *const u8)));
    let u32_ = c32.control(0.2, &z, &mut WarmStart::new()).unwrap().u;
    let u16_ = c16.control(0.2, &z, &mut WarmStart::new()).unwrap().u;
    let u8_ = c8.control(0.2, &z, &mut WarmStart::new()).unwrap().u;
    // Coarse, against the original f32 weights (the quantization's own effect, which a
    // small control need not survive); per control and relative, against the
    // dequantized twins: in_place_controllers_match_their_dequantized_f32_twins_per_control.
    for ((a, b), c) in u32_.iter().zip(&u16_).zip(&u8_) {
        assert!(
            (a - b).abs() < 1e-2 * a.abs().max(1.0),
            "f16 {b} vs f32 {a}"
        );
        assert!(
            (a - c).abs() < 5e-2 * a.abs().max(1.0),
            "int8 {c} vs f32 {a}"
        );
    }
    let mismatch = |e: BlobError, expected, found| {
        assert_eq!(e, BlobError::ElementMismatch { expected, found });
        assert!(e.to_string().contains("--element"));
    };
    mismatch(
        Quad::from_blob(&b16).unwrap_err(),
        ElementType::F32Le,
        ElementType::F16Le,
    );
    mismatch(
        QuadF16::from_blob(&b8).unwrap_err(),
        ElementType::F16Le,
        ElementType::I8RowScaled,
    );
    mismatch(
        QuadI8::from_blob(&b32).unwrap_err(),
        ElementType::I8RowScaled,
        ElementType::F32Le,
    );
}

/// The blob's bytes with the payload edited by `edit`, CRC recomputed.
fn with_payload_edit(bytes: &[u8], edit: impl FnOnce(&mut [u8])) -> AlignedBytes {
    let blob = Blob::decode(bytes).unwrap();
    let start = blob.payload_offset();
    let end = start + blob.payload_bytes().len();
    let mut body = bytes[..bytes.len() - 4].to_vec();
    edit(&mut body[start..end]);
    AlignedBytes::from(recrc(body))
}

#[test]
fn non_finite_compact_values_are_refused_with_their_parameter_index() {
    let h = quad_header();
    let w = weights(&h, 8);
    // f16: element 37 set to NaN (0x7E00) and to +∞ (0x7C00).
    for bits in [0x7E00u16, 0x7C00] {
        let b = with_payload_edit(&blob(&h, ElementType::F16Le, &w), |p| {
            p[74..76].copy_from_slice(&bits.to_le_bytes())
        });
        assert_eq!(
            Blob::decode(&b).unwrap_err(),
            BlobError::NonFiniteWeight { index: 37 }
        );
    }
    // int8: the scale of row 2 of K0 (the third f32 of the payload); K0 has 13 columns.
    let b = with_payload_edit(&blob(&h, ElementType::I8RowScaled, &w), |p| {
        p[8..12].copy_from_slice(&f32::NAN.to_le_bytes())
    });
    assert_eq!(
        Blob::decode(&b).unwrap_err(),
        BlobError::NonFiniteWeight { index: 2 * 13 }
    );
    // int8: b0 (a vector, right after K0's 8 scales and 8·13 = 104 values) element 1.
    let b = with_payload_edit(&blob(&h, ElementType::I8RowScaled, &w), |p| {
        let at = 8 * 4 + 104 + 4;
        p[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes())
    });
    assert_eq!(
        Blob::decode(&b).unwrap_err(),
        BlobError::NonFiniteWeight { index: 8 * 13 + 1 }
    );
}

#[test]
fn nonzero_padding_inside_compact_payloads_is_refused() {
    // A shape whose f16 payload and whose K0 block in int8 both need padding.
    let h = header_for(
        ProblemModel::Bicycles(Bicycles::new(1)),
        2,
        1,
        1,
        FixedPointSettings::bicycles(),
    );
    let w = weights(&h, 11);
    let count = h.network.param_count().unwrap();
    assert_eq!(count % 2, 1, "an odd count leaves two bytes of f16 padding");
    let b = with_payload_edit(&blob(&h, ElementType::F16Le, &w), |p| {
        *p.last_mut().unwrap() = 1
    });
    assert_eq!(Blob::decode(&b).unwrap_err(), BlobError::InvalidPadding);
    // K0 is 2 × 5: 2 scales, 10 values, two bytes of padding from offset 8 + 10.
    let b = with_payload_edit(&blob(&h, ElementType::I8RowScaled, &w), |p| p[19] = 0x80);
    assert_eq!(Blob::decode(&b).unwrap_err(), BlobError::InvalidPadding);
}

#[test]
fn weights_beyond_the_f16_range_are_not_representable() {
    let h = quad_header();
    let mut w = weights(&h, 12);
    w[5] = 65504.0; // the largest finite f16 is fine
    assert!(encode(&h.clone().with_element(ElementType::F16Le), &w).is_ok());
    w[5] = 70000.0;
    assert_eq!(
        encode(&h.clone().with_element(ElementType::F16Le), &w).unwrap_err(),
        BlobError::NotRepresentable {
            index: 5,
            element: ElementType::F16Le
        }
    );
    // int8 has a scale per row, so any finite weight fits.
    assert!(encode(&h.clone().with_element(ElementType::I8RowScaled), &w).is_ok());
}

#[test]
fn a_zero_row_quantizes_to_a_zero_scale() {
    let h = quad_header();
    let mut w = weights(&h, 13);
    w[..13].fill(0.0); // row 0 of K0
    let bytes = blob(&h, ElementType::I8RowScaled, &w);
    let d = Blob::decode(&bytes).unwrap();
    assert_eq!(&d.payload_bytes()[..4], &0.0f32.to_le_bytes());
    assert!(d.weight_iter().take(13).all(|x| x == 0.0));
}

#[test]
fn compact_accessors_need_an_aligned_blob() {
    let h = quad_header();
    let w = weights(&h, 14);
    for element in [ElementType::F16Le, ElementType::I8RowScaled] {
        let bytes = blob(&h, element, &w);
        let mut shifted = vec![0u8; bytes.len() + 1];
        shifted[1..].copy_from_slice(&bytes);
        let d = Blob::decode(&shifted[1..]).unwrap();
        let err = match element {
            ElementType::F16Le => QuadF16::from_blob(&shifted[1..]).unwrap_err(),
            _ => QuadI8::from_blob(&shifted[1..]).unwrap_err(),
        };
        assert!(
            matches!(err, BlobError::Misaligned { .. }),
            "{element}: {err:?}"
        );
        // weight_iter reads at any address.
        assert_eq!(d.weight_iter().count(), w.len());
    }
}

#[test]
fn an_f64_network_reads_int8_storage_like_its_dequantized_weights() {
    // The host's f64 reference over the int8 payload: the f32 row scales and vectors
    // are widened exactly.
    let h = quad_header();
    let w = weights(&h, 15);
    let bytes = blob(&h, ElementType::I8RowScaled, &w);
    let decoded = Blob::decode(&bytes).unwrap();
    let deq: Vec<f64> = decoded.weight_iter().map(f64::from).collect();
    let net8 =
        ValueNetwork::<f64, 13, 8, 3, 4, RowScaledI8>::from_storage(decoded.weights_i8().unwrap())
            .unwrap();
    let net = ValueNetwork::<f64, 13, 8, 3, 4>::new(&deq).unwrap();
    let z = [0.2f64; 12];
    let (mut g8, mut g) = ([0.0; 12], [0.0; 12]);
    let a = net8.value_gradient(0.4, &z, &mut g8).unwrap();
    let b = net.value_gradient(0.4, &z, &mut g).unwrap();
    assert!((a.value - b.value).abs() < 1e-6 * b.value.abs().max(1.0));
    for (x, y) in g8.iter().zip(&g) {
        assert!((x - y).abs() < 1e-6 * y.abs().max(1.0), "{x} vs {y}");
    }
}

#[test]
fn hand_built_int8_storage_reports_the_parameter_index_of_a_non_finite_value() {
    // Storage that never went through the decoder (from_parts): the controller still
    // refuses a NaN scale or vector entry, naming the parameter.
    let h = quad_header().with_element(ElementType::I8RowScaled);
    let w = weights(&h, 16);
    let bytes = blob(&h, ElementType::I8RowScaled, &w);
    let payload = Blob::decode(&bytes).unwrap().payload_bytes().to_vec();
    // Byte offsets: K0 = 8 scales (32 bytes) + 104 values = 136 bytes, b0 = 8 f32 (32
    // bytes), then K1's 8 scales. K1 starts at parameter 8·13 + 8 = 112, 8 columns.
    let cases = [
        (136 + 32 + 2 * 4, 112 + 2 * 8), // K1's row 2 scale → its first entry
        (136 + 4, 8 * 13 + 1),           // b0[1]
    ];
    for (at, index) in cases {
        let mut edited = AlignedBytes::from(&payload[..]).to_vec();
        edited[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let aligned = AlignedBytes::from(edited);
        let storage = RowScaledI8::new(&aligned).unwrap();
        let err = QuadI8::from_parts(h.clone(), storage).unwrap_err();
        assert_eq!(err, BlobError::NonFiniteWeight { index });
    }
}

/// The largest accepted |u_in-place − u_twin| / |u_twin| per control coordinate of an
/// int8 controller against its dequantized f32 twin (the f32 controller of the values
/// s_i q_ij): the two networks round the same numbers in another order
/// (s_i · Σ_j q_ij x_j against Σ_j (s_i q_ij) x_j), so ∇_zφ differs by f32 rounding,
/// and the fixed point by that times the solve's conditioning; since the int8 products
/// quantize their vectors to int16 (see [`INT8_ACTIVATION_RELATIVE`]) the controls
/// differ by more than f32 rounding (measured at most 1.1e-3 on the quadrotor, on a
/// control a hundredth of the largest).
const INT8_TWIN_RELATIVE: f32 = 5e-3;
/// The absolute floor of that comparison, for controls at the origin: a few f32 ulps of
/// the largest control, far under any control a sign flip or a lost row would leave.
const TWIN_FLOOR_ULPS: f32 = 8.0;
/// int8's absolute floor relative to the largest control: the int16 activations'
/// error is relative to each vector's largest entry (see [`INT8_ACTIVATION_RELATIVE`]),
/// so a control far below the largest carries it in full (measured: 3e-5 of the
/// largest, 1.3 % of a control at 0.2 % of it). A sign flip of a control above this
/// floor still fails.
const INT8_TWIN_FLOOR: f32 = 2e-4;

/// In-place f16 and int8 controllers against their dequantized f32 twins, per control
/// coordinate, relative: f16 → f32 is exact and the kernels sum in the same order, so
/// the f16 controller's controls are its twin's to the bit; int8's within
/// [`INT8_TWIN_RELATIVE`] of each coordinate's own magnitude (with a floor of
/// [`TWIN_FLOOR_ULPS`] ulps of the largest control), so that a small control with its
/// sign flipped fails. Quadrotor (unbounded controls) and three bicycles (on their
/// bounds and free), 60 random (t, z) each.
#[test]
fn in_place_controllers_match_their_dequantized_f32_twins_per_control() {
    type Bikes<'a, E> = Controller<'a, f32, Bicycles<f32>, 12, 6, 13, 8, 3, 4, E>;
    fn twin(h: &BlobHeader, compact: &[u8]) -> AlignedBytes {
        let deq: Vec<f32> = Blob::decode(compact).unwrap().weight_iter().collect();
        blob(h, ElementType::F32Le, &deq)
    }
    fn compare<const M: usize>(
        label: &str,
        points: &[(f32, Vec<f32>)],
        mut in_place: impl FnMut(f32, &[f32]) -> [f32; M],
        mut twin: impl FnMut(f32, &[f32]) -> [f32; M],
        exact: bool,
    ) -> f32 {
        let mut worst = 0.0f32;
        let mut small = 0;
        for (t, z) in points {
            let (a, b) = (in_place(*t, z), twin(*t, z));
            let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs()));
            small += b.iter().filter(|y| y.abs() < 0.1 * scale).count();
            if exact {
                assert_eq!(
                    a.map(f32::to_bits),
                    b.map(f32::to_bits),
                    "{label}: {a:?} vs {b:?}"
                );
                continue;
            }
            let floor = (TWIN_FLOOR_ULPS * f32::EPSILON).max(INT8_TWIN_FLOOR) * scale;
            for (x, y) in a.iter().zip(&b) {
                let e = (x - y).abs();
                assert!(
                    e <= INT8_TWIN_RELATIVE * y.abs() + floor,
                    "{label}: in place {x} vs twin {y} (t = {t}, z = {z:?})"
                );
                if y.abs() > floor {
                    worst = worst.max(e / y.abs());
                }
            }
        }
        println!("{label}: worst per-control relative difference {worst:.2e}, {small} controls under a tenth of the largest");
        worst
    }
    let mut rng = common::SplitMix(17);
    let mut points = |n: usize, horizon: f32, spread: f32| -> Vec<(f32, Vec<f32>)> {
        (0..60)
            .map(|_| {
                let t = horizon * 0.5 * (rng.uniform() as f32 + 1.0);
                let z = (0..n).map(|_| spread * rng.uniform() as f32).collect();
                (t, z)
            })
            .collect()
    };
    // Quadrotor.
    let h = quad_header();
    let w = weights(&h, 18);
    let qp = points(12, 2.0, 1.0);
    let (b16, b8) = (
        blob(&h, ElementType::F16Le, &w),
        blob(&h, ElementType::I8RowScaled, &w),
    );
    let (t16, t8) = (twin(&h, &b16), twin(&h, &b8));
    let (c16, c8) = (
        QuadF16::from_blob(&b16).unwrap(),
        QuadI8::from_blob(&b8).unwrap(),
    );
    let (ct16, ct8) = (
        Quad::from_blob(&t16).unwrap(),
        Quad::from_blob(&t8).unwrap(),
    );
    let arr = |z: &[f32]| -> [f32; 12] { z.try_into().unwrap() };
    compare::<4>(
        "quadrotor f16",
        &qp,
        |t, z| c16.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        |t, z| ct16.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        true,
    );
    compare::<4>(
        "quadrotor int8",
        &qp,
        |t, z| c8.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        |t, z| ct8.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        false,
    );
    // Three bicycles.
    let h = bikes_header();
    let w = weights(&h, 19);
    let bp = points(12, 2.0, 1.0);
    let (b16, b8) = (
        blob(&h, ElementType::F16Le, &w),
        blob(&h, ElementType::I8RowScaled, &w),
    );
    let (t16, t8) = (twin(&h, &b16), twin(&h, &b8));
    let c16 = Bikes::<&[f16]>::from_blob(&b16).unwrap();
    let c8 = Bikes::<RowScaledI8>::from_blob(&b8).unwrap();
    let (ct16, ct8) = (
        Bikes::<&[f32]>::from_blob(&t16).unwrap(),
        Bikes::<&[f32]>::from_blob(&t8).unwrap(),
    );
    compare::<6>(
        "3 bicycles f16",
        &bp,
        |t, z| c16.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        |t, z| ct16.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        true,
    );
    compare::<6>(
        "3 bicycles int8",
        &bp,
        |t, z| c8.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        |t, z| ct8.control(t, &arr(z), &mut WarmStart::new()).unwrap().u,
        false,
    );
}
