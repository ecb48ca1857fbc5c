//! Re-encodes a controller blob with another weight element type (the compact PIL
//! fixtures in docs/perf/blobs are made with it; see scripts/make-compact-blobs.sh):
//!
//! ```sh
//! cargo run --release -p firmware-sim --example reencode_blob -- IN.blob f16|int8|f32 OUT.blob
//! ```
//!
//! The weights are read from the input in f32 (`Blob::weight_iter`) and written by
//! `controller_core::blob::encode` with the header's element type replaced.

use std::process::ExitCode;

use controller_core::blob::{encode, Blob, ElementType};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [input, element, output] = args.as_slice() else {
        eprintln!("usage: reencode_blob IN.blob f32|f16|int8 OUT.blob");
        return ExitCode::from(2);
    };
    let element = match element.as_str() {
        "f32" => ElementType::F32Le,
        "f16" => ElementType::F16Le,
        "int8" => ElementType::I8RowScaled,
        other => {
            eprintln!("unknown element type {other:?} (f32, f16 or int8)");
            return ExitCode::from(2);
        }
    };
    let bytes = match std::fs::read(input) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("cannot read {input}: {e}");
            return ExitCode::FAILURE;
        }
    };
    let blob = match Blob::decode(&bytes) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("{input} is not a valid blob: {e}");
            return ExitCode::FAILURE;
        }
    };
    let weights: Vec<f32> = blob.weight_iter().collect();
    let header = blob.header().clone().with_element(element);
    let out = match encode(&header, &weights) {
        Ok(o) => o,
        Err(e) => {
            eprintln!("cannot encode: {e}");
            return ExitCode::FAILURE;
        }
    };
    if let Err(e) = std::fs::write(output, &out) {
        eprintln!("cannot write {output}: {e}");
        return ExitCode::FAILURE;
    }
    println!("{output}: {} bytes ({element:?})", out.len());
    ExitCode::SUCCESS
}
