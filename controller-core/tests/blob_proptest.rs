//! Robustness of the decoder: mutated blobs never panic and are always rejected.
//!
//! * `mutated_blobs_are_rejected`: 100,000 random truncations, bit flips (1 to 8 bits),
//!   byte insertions and deletions of the committed fixtures. Every one must give an
//!   error from `Blob::decode` and from `Controller::from_blob` (the CRC catches every
//!   flip of up to 32 consecutive bits, and any other change with probability
//!   1 − 2⁻³²), and none may panic.
//! * `mutations_behind_a_valid_crc_never_panic`: the same mutations with the CRC then
//!   recomputed, so that the header decoder and every later check see the corrupted
//!   bytes. These may decode (a flipped weight bit gives another valid network), but
//!   must never panic, and a controller that loads must compute a control.
//!
//! The fixtures are the three committed f32 blobs and the same quadrotor and tiny
//! bicycle networks re-encoded as f16 and row-scaled int8, loaded by controllers
//! compiled for each element type.

use std::sync::LazyLock;

use controller_core::blob::{crc32, encode, AlignedBytes, Blob, ElementType};
use controller_core::controller::{Controller, WarmStart};
use controller_core::value_net::{f16, RowScaledI8};
use controller_core::{Bicycles, Quadrotor};
use proptest::prelude::*;
use proptest::sample::Index;

static COMMITTED: [&[u8]; 3] = [
    include_bytes!("../../tests/fixtures/quadrotor_w8.blob"),
    include_bytes!("../../tests/fixtures/bicycles3_w8.blob"),
    include_bytes!("../../tests/fixtures/tiny_bicycle.blob"),
];

/// The committed blobs, then the quadrotor and the tiny bicycle as f16 and int8.
static FIXTURES: LazyLock<Vec<Vec<u8>>> = LazyLock::new(|| {
    let mut all: Vec<Vec<u8>> = COMMITTED.iter().map(|b| b.to_vec()).collect();
    for f32_blob in [COMMITTED[0], COMMITTED[2]] {
        let blob = Blob::decode(f32_blob).unwrap();
        let weights: Vec<f32> = blob.weight_iter().collect();
        for element in [ElementType::F16Le, ElementType::I8RowScaled] {
            all.push(encode(&blob.header().clone().with_element(element), &weights).unwrap());
        }
    }
    all
});
const FIXTURE_COUNT: usize = 7;

type QuadW8<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>;
type QuadW8F16<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4, &'a [f16]>;
type QuadW8I8<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4, RowScaledI8<'a>>;
type BikesW8<'a> = Controller<'a, f32, Bicycles<f32>, 12, 6, 13, 8, 3, 4>;
type TinyBike<'a> = Controller<'a, f32, Bicycles<f32>, 4, 2, 5, 2, 1, 1>;
type TinyBikeF16<'a> = Controller<'a, f32, Bicycles<f32>, 4, 2, 5, 2, 1, 1, &'a [f16]>;
type TinyBikeI8<'a> = Controller<'a, f32, Bicycles<f32>, 4, 2, 5, 2, 1, 1, RowScaledI8<'a>>;

#[derive(Clone, Debug)]
enum Mutation {
    /// Keep this many bytes (less than the length).
    Truncate(Index),
    /// Flip these bits (byte index, bit).
    Flip(Vec<(Index, u8)>),
    /// Insert a byte before this position.
    Insert(Index, u8),
    /// Delete the byte at this position.
    Delete(Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<Index>().prop_map(Mutation::Truncate),
        prop::collection::vec((any::<Index>(), 0u8..8), 1..=1).prop_map(Mutation::Flip),
        prop::collection::vec((any::<Index>(), 0u8..8), 2..=8).prop_map(Mutation::Flip),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<Index>().prop_map(Mutation::Delete),
    ]
}

fn apply(blob: &[u8], m: &Mutation) -> Vec<u8> {
    let mut out = blob.to_vec();
    match m {
        Mutation::Truncate(i) => out.truncate(i.index(blob.len())),
        Mutation::Flip(bits) => {
            for (i, bit) in bits {
                out[i.index(blob.len())] ^= 1 << bit;
            }
        }
        Mutation::Insert(i, b) => out.insert(i.index(blob.len() + 1), *b),
        Mutation::Delete(i) => {
            out.remove(i.index(blob.len()));
        }
    }
    out
}

/// Loads `bytes` into every compiled controller; returns whether any loaded, and if so
/// computes one control with it.
fn load_everywhere(bytes: &AlignedBytes) -> bool {
    let z12 = [0.1f32; 12];
    let mut loaded = false;
    if let Ok(c) = QuadW8::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &z12, &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = BikesW8::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &z12, &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = TinyBike::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &[0.1; 4], &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = QuadW8F16::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &z12, &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = QuadW8I8::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &z12, &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = TinyBikeF16::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &[0.1; 4], &mut WarmStart::new()).unwrap();
    }
    if let Ok(c) = TinyBikeI8::from_blob(bytes) {
        loaded = true;
        let _ = c.control(0.5, &[0.1; 4], &mut WarmStart::new()).unwrap();
    }
    loaded
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 100_000,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutated_blobs_are_rejected(which in 0usize..FIXTURE_COUNT, m in mutation()) {
        let original = &FIXTURES[which][..];
        let bytes = apply(original, &m);
        // Two flips of the same bit cancel: that is the original, not a mutation.
        prop_assume!(bytes != original);
        prop_assert!(Blob::decode(&bytes).is_err(), "accepted: {:?}", m);
        prop_assert!(!load_everywhere(&AlignedBytes::from(bytes)));
    }
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 20_000,
        ..ProptestConfig::default()
    })]

    #[test]
    fn mutations_behind_a_valid_crc_never_panic(which in 0usize..FIXTURE_COUNT, m in mutation()) {
        let mut bytes = apply(&FIXTURES[which], &m);
        if bytes.len() >= 4 {
            let end = bytes.len() - 4;
            let crc = crc32(&bytes[..end]);
            bytes[end..].copy_from_slice(&crc.to_le_bytes());
        }
        let decoded = Blob::decode(&bytes).is_ok();
        let loaded = load_everywhere(&AlignedBytes::from(bytes));
        // A controller only ever loads what decodes.
        prop_assert!(decoded || !loaded);
    }
}

#[test]
fn the_fixtures_themselves_load() {
    assert_eq!(FIXTURES.len(), FIXTURE_COUNT);
    for f in FIXTURES.iter() {
        assert!(Blob::decode(f).is_ok());
        assert!(load_everywhere(&AlignedBytes::from(&f[..])));
    }
    // Each compact fixture loads into exactly its own element type's controller.
    for (f, element) in FIXTURES[3..]
        .iter()
        .zip([ElementType::F16Le, ElementType::I8RowScaled].repeat(2))
    {
        assert_eq!(Blob::decode(f).unwrap().element(), element);
        let bytes = AlignedBytes::from(&f[..]);
        assert!(QuadW8::from_blob(&bytes).is_err() && TinyBike::from_blob(&bytes).is_err());
    }
}

/// The mutations behind a valid CRC reach both outcomes: with a fixed seed, 2,000 of the
/// property's mutations (the same strategy) decode in part and are refused in part, and
/// some of those that decode load into a controller. Without this, a decoder that
/// refused everything (or a strategy that only made undecodable bytes) would pass
/// `mutations_behind_a_valid_crc_never_panic` unseen.
#[test]
fn mutations_behind_a_valid_crc_decode_in_part() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let strategy = (0usize..FIXTURE_COUNT, mutation());
    let cases = 2_000;
    let (mut decoded, mut loaded) = (0usize, 0usize);
    for _ in 0..cases {
        let (which, m) = strategy.new_tree(&mut runner).unwrap().current();
        let mut bytes = apply(&FIXTURES[which], &m);
        if bytes.len() >= 4 {
            let end = bytes.len() - 4;
            let crc = crc32(&bytes[..end]);
            bytes[end..].copy_from_slice(&crc.to_le_bytes());
        }
        if Blob::decode(&bytes).is_ok() {
            decoded += 1;
            if load_everywhere(&AlignedBytes::from(bytes)) {
                loaded += 1;
            }
        }
    }
    eprintln!("of {cases} mutations behind a valid CRC: {decoded} decode, {loaded} load");
    // Bit flips (two of the five kinds) mostly land in the weights, which decode;
    // truncations, insertions and deletions change the length and are refused.
    assert!(
        decoded * 10 >= cases && decoded * 10 <= cases * 9,
        "{decoded} of {cases} decode: not between 10 % and 90 %"
    );
    assert!(
        loaded * 20 >= cases,
        "only {loaded} of {cases} load into a controller"
    );
}
