//! The committed blob fixtures (`tests/fixtures/`): their generator, and the Python
//! reader `scripts/read_blob.py` checked against the Rust decoder.
//!
//! The fixtures pin the blob format. This test regenerates them in memory from the
//! deterministic specification below and requires the committed files to be identical,
//! so any change of the encoding (or of `weights.json`) fails here first. After a
//! deliberate, versioned format change, rewrite them with
//!
//! ```sh
//! BLESS_FIXTURES=1 cargo test -p e2e-tests --test blob_fixtures
//! ```
//!
//! and review the diff (the `.weights.json` files are readable).

use std::path::{Path, PathBuf};
use std::process::Command;

use controller_core::blob::{Blob, BlobHeader, ElementType, GradientMode, Provenance};
use controller_core::value_net::Tensor;
use controller_core::{
    Bicycles, FixedPointSettings, NetworkShape, Problem, ProblemModel, Quadrotor,
};
use host_trainer::export::{weights_to_json, write_blob};

// The generator of tests/fixtures/pendulum_w16.blob (a trained controller of the user
// problem of examples/pendulum), shared with its example binary.
#[path = "../examples/pendulum_blob.rs"]
mod pendulum_blob;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// splitmix64: deterministic, no dependency.
struct SplitMix(u64);

impl SplitMix {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }
}

/// Xavier-uniform-like weights (w, biases and c smaller), scaled by `scale`.
fn params(shape: &NetworkShape, seed: u64, scale: f64) -> Vec<f64> {
    let mut rng = SplitMix(seed);
    let mut out = Vec::new();
    for t in shape.tensors().unwrap() {
        let bound = match t.name {
            Tensor::K(_) | Tensor::A => (6.0 / (t.rows + t.cols) as f64).sqrt(),
            Tensor::W => 1.0,
            _ => 0.1,
        };
        out.extend((0..t.len()).map(|_| scale * bound * rng.uniform()));
    }
    out
}

struct Fixture {
    name: &'static str,
    header: BlobHeader,
    params: Vec<f64>,
}

fn header(
    problem: ProblemModel<f64>,
    width: usize,
    depth: usize,
    rank: usize,
    solver: FixedPointSettings<f64>,
    provenance: Provenance,
) -> BlobHeader {
    let shape = NetworkShape {
        input_dim: problem.state_dim() + 1,
        width,
        depth,
        rank,
    };
    BlobHeader::new(problem, shape, solver, provenance).unwrap()
}

/// The fixtures. Tight solver tolerance so that their control values can be checked
/// against an exact oracle to 1e-4 (controller-core/tests/fixtures.rs).
fn fixtures() -> Vec<Fixture> {
    let solver = FixedPointSettings {
        step_size: 0.1,
        tol: 1e-5,
        max_iter: 2000,
        max_halvings: 20,
    };
    let quad = header(
        ProblemModel::Quadrotor(Quadrotor::default()),
        8,
        3,
        4,
        solver,
        Provenance {
            seed: 20_260_101,
            epochs: 600,
            mode: GradientMode::Jfb,
            final_loss: 1.234375,
        },
    );
    let bikes = header(
        ProblemModel::Bicycles(Bicycles::new(3)),
        8,
        3,
        4,
        solver,
        Provenance {
            seed: 7,
            epochs: 150,
            mode: GradientMode::Unrolled { k: 5 },
            final_loss: 42.5,
        },
    );
    let tiny = header(
        ProblemModel::Bicycles(Bicycles::new(1)),
        2,
        1,
        1,
        FixedPointSettings::bicycles(),
        Provenance {
            seed: 1,
            epochs: 2,
            mode: GradientMode::Jfb,
            final_loss: 0.5,
        },
    );
    vec![
        Fixture {
            name: "quadrotor_w8",
            params: params(&quad.network, 1, 1.0),
            header: quad,
        },
        Fixture {
            name: "bicycles3_w8",
            params: params(&bikes.network, 2, 0.5),
            header: bikes,
        },
        Fixture {
            name: "tiny_bicycle",
            params: (0..tiny.payload.len)
                .map(|i| f64::from(i) / 16.0 - 0.75)
                .collect(),
            header: tiny,
        },
    ]
}

#[test]
fn fixtures_are_up_to_date() {
    let bless = std::env::var_os("BLESS_FIXTURES").is_some_and(|v| v == "1");
    let dir = workspace().join("tests/fixtures");
    for f in fixtures() {
        let blob = write_blob(&f.header, &f.params).unwrap();
        let json = weights_to_json(&f.header, &f.params).unwrap();
        let blob_path = dir.join(format!("{}.blob", f.name));
        let json_path = dir.join(format!("{}.weights.json", f.name));
        if bless {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&blob_path, &blob).unwrap();
            std::fs::write(&json_path, &json).unwrap();
            continue;
        }
        let hint = "the blob or weights.json encoding changed; if deliberate (new format \
                    version), run BLESS_FIXTURES=1 cargo test -p e2e-tests --test blob_fixtures";
        assert!(
            std::fs::read(&blob_path).unwrap() == blob,
            "{}: {hint}",
            blob_path.display()
        );
        assert!(
            std::fs::read_to_string(&json_path).unwrap() == json,
            "{}: {hint}",
            json_path.display()
        );
    }
}

/// `tests/fixtures/pendulum_w16.blob` is what its generator writes, byte for byte: 200
/// Adam steps of the pendulum with every engine setting given (f64 products, f32
/// weights; `tests/examples/pendulum_blob.rs`). CI's PIL step and
/// docs/perf/pil/pendulum_w16.json measure this file.
#[test]
fn pendulum_fixture_reproduces_from_its_generator() {
    let start = std::time::Instant::now();
    let (bytes, loss) = pendulum_blob::pendulum_blob().unwrap();
    eprintln!(
        "pendulum_w16.blob: trained in {:.1} s, final loss {loss}",
        start.elapsed().as_secs_f64()
    );
    let path = workspace().join("tests/fixtures/pendulum_w16.blob");
    assert!(
        std::fs::read(&path).unwrap() == bytes,
        "{}: tests/examples/pendulum_blob.rs writes other bytes; if deliberate, run \
         cargo run -p e2e-tests --example pendulum_blob -- tests/fixtures/pendulum_w16.blob \
         and re-measure docs/perf/pil/pendulum_w16.json",
        path.display()
    );
}

/// The Python reader against the Rust decoder on every fixture in every element type
/// (the committed f32 blobs, and their f16 and int8 exports written to a temporary
/// directory): the same header, payload offset and size, and bit for bit the same f32
/// weights (f16 widened, int8 as s_i · q_ij rounded to f32).
#[test]
fn python_reader_agrees_with_the_rust_decoder() {
    let script = workspace().join("scripts/read_blob.py");
    let dir = tempfile::tempdir().unwrap();
    for f in fixtures() {
        for element in ElementType::ALL {
            let path = if element == ElementType::F32Le {
                workspace().join(format!("tests/fixtures/{}.blob", f.name))
            } else {
                let path = dir.path().join(format!("{}_{element}.blob", f.name));
                let header = f.header.clone().with_element(element);
                std::fs::write(&path, write_blob(&header, &f.params).unwrap()).unwrap();
                path
            };
            let what = format!("{} as {element}", f.name);
            let out = Command::new("python3")
                .arg(&script)
                .arg(&path)
                .arg("--json")
                .output()
                .expect("python3 must be installed");
            assert!(
                out.status.success(),
                "{what}: read_blob.py failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let blob = Blob::decode(&bytes).unwrap();
            assert_eq!(blob.element(), element, "{what}");
            // The script prints the header in serde's JSON shape: it must be the same
            // header.
            let header: BlobHeader = serde_json::from_value(v["header"].clone()).unwrap();
            assert_eq!(&header, blob.header(), "{what}");
            assert_eq!(v["version"], 2);
            assert_eq!(v["payload_offset"], blob.payload_offset(), "{what}");
            assert_eq!(v["payload_bytes"], blob.payload_bytes().len(), "{what}");
            let weights: Vec<f64> = serde_json::from_value(v["weights"].clone()).unwrap();
            let rust: Vec<f64> = blob.weight_iter().map(f64::from).collect();
            assert_eq!(weights, rust, "{what}");
            // The plain-text summary works too.
            let out = Command::new("python3")
                .arg(&script)
                .arg(&path)
                .output()
                .unwrap();
            assert!(out.status.success());
            let text = String::from_utf8_lossy(&out.stdout);
            assert!(text.contains("crc32 ok"), "{what}: {text}");
            assert!(text.contains(&format!("{element:?}")), "{what}: {text}");
        }
    }
}

/// The Python reader reads the frozen version-1 fixtures as the Rust decoder does: the
/// header upgraded to the version-2 shape (the same header as the version-2 twin's) and
/// the same weights.
#[test]
fn python_reader_upgrades_version_1_blobs_as_the_rust_decoder_does() {
    for f in fixtures() {
        let path = workspace().join(format!("tests/fixtures/v1/{}.blob", f.name));
        let out = Command::new("python3")
            .arg(workspace().join("scripts/read_blob.py"))
            .arg(&path)
            .arg("--json")
            .output()
            .expect("python3 must be installed");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["version"], 1);
        let bytes = std::fs::read(&path).unwrap();
        let blob = Blob::decode(&bytes).unwrap();
        assert_eq!(blob.version(), 1);
        let header: BlobHeader = serde_json::from_value(v["header"].clone()).unwrap();
        assert_eq!(&header, blob.header(), "{}", f.name);
        assert_eq!(
            &header, &f.header,
            "{}: the version-2 fixture's header",
            f.name
        );
        let weights: Vec<f64> = serde_json::from_value(v["weights"].clone()).unwrap();
        let rust: Vec<f64> = blob.weight_iter().map(f64::from).collect();
        assert_eq!(weights, rust, "{}", f.name);
    }
}

/// A non-zero byte in the padding of a compact payload (with a valid CRC) is refused by
/// both readers.
#[test]
fn both_readers_reject_non_zero_payload_padding() {
    let dir = tempfile::tempdir().unwrap();
    let mut checked = Vec::new();
    for f in fixtures() {
        for element in [ElementType::F16Le, ElementType::I8RowScaled] {
            let header = f.header.clone().with_element(element);
            let good = write_blob(&header, &f.params).unwrap();
            let offset = Blob::decode(&good).unwrap().payload_offset();
            // The first padding byte of the payload, if this shape has one.
            let pad = match element {
                ElementType::F16Le => {
                    let n = f.params.len();
                    (n % 2 == 1).then_some(offset + 2 * n)
                }
                _ => {
                    let mut pos = offset;
                    let mut found = None;
                    for info in header.network.tensors().unwrap() {
                        if controller_core::value_net::is_matrix(&info) {
                            pos += 4 * info.rows;
                            if info.len() % 4 != 0 && found.is_none() {
                                found = Some(pos + info.len());
                            }
                            pos += info.len().div_ceil(4) * 4;
                        } else {
                            pos += 4 * info.len();
                        }
                    }
                    found
                }
            };
            let Some(pad) = pad else { continue };
            checked.push(format!("{} {element}", f.name));
            let mut bad = good.clone();
            bad[pad] = 1;
            let body = bad.len() - 4;
            let crc = controller_core::blob::crc32(&bad[..body]);
            bad[body..].copy_from_slice(&crc.to_le_bytes());
            assert!(Blob::decode(&bad).is_err(), "{} {element}", f.name);
            let path = dir.path().join(format!("{}_{element}_pad.blob", f.name));
            std::fs::write(&path, &bad).unwrap();
            let out = Command::new("python3")
                .arg(workspace().join("scripts/read_blob.py"))
                .arg(&path)
                .output()
                .unwrap();
            assert!(!out.status.success(), "{} {element}", f.name);
            assert!(
                String::from_utf8_lossy(&out.stderr).contains("padding"),
                "{} {element}: {}",
                f.name,
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    println!("padding checked in {checked:?}");
    assert!(
        checked.len() >= 2,
        "the fixtures have no padded payload: {checked:?}"
    );
}

#[test]
fn python_reader_rejects_a_corrupted_blob() {
    let path = workspace().join("tests/fixtures/tiny_bicycle.blob");
    let mut bytes = std::fs::read(path).unwrap();
    bytes[40] ^= 1;
    let dir = std::env::temp_dir().join(format!("jfb-read-blob-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.blob");
    std::fs::write(&bad, &bytes).unwrap();
    let out = Command::new("python3")
        .arg(workspace().join("scripts/read_blob.py"))
        .arg(&bad)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("checksum"));
    let _ = std::fs::remove_dir_all(dir);
}

/// The hex dump in docs/blob-format.md is the tiny fixture.
#[test]
fn documented_hex_example_is_the_tiny_fixture() {
    let doc = std::fs::read_to_string(workspace().join("docs/blob-format.md")).unwrap();
    let start = doc
        .find("<!-- hex-example-start -->")
        .expect("start marker");
    let end = doc.find("<!-- hex-example-end -->").expect("end marker");
    let mut bytes = Vec::new();
    for line in doc[start..end].lines() {
        // xxd lines: "00000000: 4a46 4243 ...  ASCII"
        let Some((offset, rest)) = line.split_once(": ") else {
            continue;
        };
        if offset.len() != 8 || !offset.chars().all(|c| c.is_ascii_hexdigit()) {
            continue;
        }
        let hex: String = rest
            .chars()
            .take(40)
            .filter(|c| !c.is_whitespace())
            .collect();
        for pair in hex.as_bytes().chunks(2) {
            bytes.push(u8::from_str_radix(std::str::from_utf8(pair).unwrap(), 16).unwrap());
        }
    }
    let fixture = std::fs::read(workspace().join("tests/fixtures/tiny_bicycle.blob")).unwrap();
    assert_eq!(bytes, fixture);
}

/// Issue 25, item 8: both readers refuse an int8 row whose scale times its largest |q|
/// overflows f32, and the value −128; both accept a scale just below the overflow.
#[test]
fn item_8_both_readers_refuse_unloadable_int8_rows() {
    let dir = tempfile::tempdir().unwrap();
    let f = fixtures().into_iter().next().unwrap();
    let header = f.header.clone().with_element(ElementType::I8RowScaled);
    let good = write_blob(&header, &f.params).unwrap();
    let offset = Blob::decode(&good).unwrap().payload_offset();
    let q0 = offset + 4 * header.network.width;
    let q_max = good[q0..q0 + header.network.input_dim]
        .iter()
        .map(|&b| (b as i8).unsigned_abs())
        .max()
        .unwrap();
    assert_eq!(q_max, 127);
    let python = |bytes: &[u8], name: &str| {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        Command::new("python3")
            .arg(workspace().join("scripts/read_blob.py"))
            .arg(&path)
            .output()
            .unwrap()
    };
    let patched = |at: usize, bytes: &[u8]| {
        let mut b = good.clone();
        b[at..at + bytes.len()].copy_from_slice(bytes);
        let body = b.len() - 4;
        let crc = controller_core::blob::crc32(&b[..body]);
        b[body..].copy_from_slice(&crc.to_le_bytes());
        b
    };
    // The largest f32 scale s with s·127 finite, and the next one up.
    let limit = f32::MAX / 127.0;
    let finite = (limit * 127.0).is_finite();
    let (ok, bad) = if finite {
        (limit, f32::from_bits(limit.to_bits() + 1))
    } else {
        (f32::from_bits(limit.to_bits() - 1), limit)
    };
    assert!((ok * 127.0).is_finite() && !(bad * 127.0).is_finite());
    for (what, bytes, accepted) in [
        ("minus 128", patched(q0 + 1, &[0x80]), false),
        (
            "overflowing scale",
            patched(offset, &bad.to_le_bytes()),
            false,
        ),
        (
            "largest finite scale",
            patched(offset, &ok.to_le_bytes()),
            true,
        ),
    ] {
        assert_eq!(Blob::decode(&bytes).is_ok(), accepted, "{what}: Rust");
        let out = python(&bytes, &format!("{}.blob", what.replace(' ', "_")));
        assert_eq!(
            out.status.success(),
            accepted,
            "{what}: Python: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
