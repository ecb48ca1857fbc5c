//! Export of trained weights: the controller blob and `weights.json`.
//!
//! * The **blob** (`controller_core::blob`, layout in `docs/blob-format.md`) is what the
//!   controller loads: header + weights + CRC. [`write_blob`] rounds the f64
//!   parameters to f32 (rejecting values that overflow f32), then stores them in the
//!   header's `payload.element` (f32, f16 or row-scaled int8; `host-trainer export
//!   --element`); [`read_blob`] decodes a blob of any element type from bytes at any
//!   alignment and returns the weights widened to f64 (exact).
//! * **`weights.json`** (layout in `docs/weights-format.md`) holds the same header and
//!   the f64 parameters tensor by tensor, for inspection and for other tools:
//!
//!   ```json
//!   { "format": "jfb-weights", "version": 2, "header": { … },
//!     "tensors": [ { "name": "K0", "shape": [W, d], "data": [ … row-major … ] }, … ] }
//!   ```
//!
//!   Version 2 holds the header of blob format version 2 (the problem as a record: id,
//!   name, constants by name); version-1 files (the problem as a built-in variant) are
//!   read and upgraded, as version-1 blobs are.
//!
//!   Floats are written in their shortest round-trip form and read with serde_json's
//!   `float_roundtrip`, so f64 parameters survive a round trip bit for bit. Reading
//!   validates everything (format, version, header, tensor names, shapes, counts,
//!   finiteness) and reports the first problem as an [`ExportError`].
//!
//! The parameter order is `controller_core::NetworkShape`'s (`K0, b0, K1, b1, …, w, A,
//! c, b`); a flat parameter vector converts to and from the tensors with
//! [`WeightsFile::new`] and [`WeightsFile::params`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use controller_core::blob::v1::HeaderV1;
use controller_core::blob::{self, AlignedBytes, Blob, BlobError, BlobHeader};
use controller_core::value_net::{Tensor, TensorInfo};
use host_support::problems::HostProblem;
use serde::{Deserialize, Serialize};

use host_support::atomic::{write_atomic, WriteError};

/// The value of `weights.json`'s `"format"`.
pub const WEIGHTS_FORMAT: &str = "jfb-weights";
/// The `weights.json` version this module writes (it reads this one and version 1).
pub const WEIGHTS_VERSION: u32 = 2;

/// Why weights could not be exported or imported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The text is not JSON of the `weights.json` structure (with serde's position).
    #[error("not a valid weights.json: {0}")]
    Json(#[from] serde_json::Error),
    /// `"format"` is not `"jfb-weights"`.
    #[error("weights.json: \"format\" is {found:?}, expected \"jfb-weights\"")]
    Format {
        /// The value found.
        found: String,
    },
    /// An unsupported `"version"`.
    #[error("weights.json: version {found} is not supported (this build reads versions 1 and 2)")]
    Version {
        /// The version found.
        found: u32,
    },
    /// The header is invalid, or a blob could not be decoded or encoded.
    #[error("{0}")]
    Blob(#[from] BlobError),
    /// Not the number of tensors the header's network shape has.
    #[error("weights.json: {found} tensors, the network needs {expected} (K0, b0, …, w, A, c, b)")]
    TensorCount {
        /// 2·nTh + 4.
        expected: usize,
        /// Tensors found.
        found: usize,
    },
    /// A tensor out of order or misnamed.
    #[error("weights.json: tensor {index} is named {found:?}, expected {expected:?}")]
    TensorName {
        /// Position in `"tensors"`.
        index: usize,
        /// The name the order requires.
        expected: String,
        /// The name found.
        found: String,
    },
    /// A tensor's `"shape"` is not the one the network shape implies.
    #[error("weights.json: tensor {name} has shape {found:?}, expected {expected:?}")]
    TensorShape {
        /// Tensor name.
        name: String,
        /// The required shape.
        expected: Vec<usize>,
        /// The shape found.
        found: Vec<usize>,
    },
    /// A tensor's `"data"` does not have as many values as its shape.
    #[error("weights.json: tensor {name} has {found} values, its shape needs {expected}")]
    TensorLength {
        /// Tensor name.
        name: String,
        /// Product of the shape.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// A flat parameter vector of the wrong length.
    #[error("{found} parameters given, the network needs {expected}")]
    ParamCount {
        /// The shape's parameter count.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// A parameter is NaN or ±∞.
    #[error("parameter {index} ({tensor}) is not finite")]
    NonFinite {
        /// Index in the flat parameter vector.
        index: usize,
        /// The tensor it belongs to.
        tensor: String,
    },
    /// A parameter is finite in f64 but overflows f32.
    #[error("parameter {index} = {value:e} does not fit in f32 (the blob's element type)")]
    F32Overflow {
        /// Index in the flat parameter vector.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A parameter beyond f16's finite range (±65504) for an f16 blob.
    #[error("parameter {index} ({tensor}) = {value:e} does not fit in f16 (the blob's element type; its finite range is ±65504)")]
    F16Overflow {
        /// Index in the flat parameter vector.
        index: usize,
        /// The tensor it belongs to.
        tensor: String,
        /// The value.
        value: f64,
    },
    /// A file could not be read.
    #[error("could not read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A file could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// One tensor of `weights.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorData {
    /// `K0`, `b0`, …, `w`, `A`, `c` or `b`.
    pub name: String,
    /// `[rows, cols]` for `K{l}` and `A`, `[len]` for the vectors, `[1]` for `b`.
    pub shape: Vec<usize>,
    /// The values, row-major.
    pub data: Vec<f64>,
}

/// The content of `weights.json` (read with [`WeightsFile::from_json`], which upgrades a
/// version-1 header).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct WeightsFile {
    /// Always [`WEIGHTS_FORMAT`].
    pub format: String,
    /// [`WEIGHTS_VERSION`] (a version-1 file reads as version 2).
    pub version: u32,
    /// The blob header (problem, shape, solver, provenance, payload length).
    pub header: BlobHeader,
    /// The tensors in parameter order.
    pub tensors: Vec<TensorData>,
}

/// The JSON shape of a tensor: matrices `[rows, cols]`, vectors `[len]`, `b` `[1]`.
fn json_shape(info: &TensorInfo) -> Vec<usize> {
    match info.name {
        Tensor::K(_) | Tensor::A => vec![info.rows, info.cols],
        _ => vec![info.len()],
    }
}

/// The tensors of a validated header's network, in order.
fn tensor_infos(header: &BlobHeader) -> Result<Vec<TensorInfo>, ExportError> {
    header.validate()?;
    Ok(header
        .network
        .tensors()
        .map_err(|_| BlobError::InvalidHeader {
            reason: "network shape",
        })?
        .collect())
}

/// Checks a flat parameter vector against a validated header: length and finiteness.
fn check_params(header: &BlobHeader, params: &[f64]) -> Result<Vec<TensorInfo>, ExportError> {
    let infos = tensor_infos(header)?;
    let expected = header.payload.len as usize;
    if params.len() != expected {
        return Err(ExportError::ParamCount {
            expected,
            found: params.len(),
        });
    }
    if let Some(index) = params.iter().position(|p| !p.is_finite()) {
        let tensor = infos
            .iter()
            .find(|t| t.range().contains(&index))
            .map(|t| t.name.to_string())
            .unwrap_or_default();
        return Err(ExportError::NonFinite { index, tensor });
    }
    Ok(infos)
}

/// The parameter of largest magnitude of a flat vector checked against `header`: its
/// index, value and tensor name (`None` for an empty or mismatched vector).
pub fn largest_param(header: &BlobHeader, params: &[f64]) -> Option<(usize, f64, String)> {
    let infos = tensor_infos(header).ok()?;
    let (index, &value) = params
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))?;
    let tensor = infos
        .iter()
        .find(|t| t.range().contains(&index))
        .map(|t| t.name.to_string())?;
    Some((index, value, tensor))
}

impl WeightsFile {
    /// The file for `header` and the flat parameter vector `params` (NetworkShape
    /// order), after checking both.
    pub fn new(header: &BlobHeader, params: &[f64]) -> Result<Self, ExportError> {
        let infos = check_params(header, params)?;
        let tensors = infos
            .iter()
            .map(|info| TensorData {
                name: info.name.to_string(),
                shape: json_shape(info),
                data: params[info.range()].to_vec(),
            })
            .collect();
        Ok(Self {
            format: WEIGHTS_FORMAT.to_owned(),
            version: WEIGHTS_VERSION,
            header: header.clone(),
            tensors,
        })
    }

    /// Checks the file: format, version, header, and every tensor's name, shape, value
    /// count and finiteness against the header's network shape.
    pub fn validate(&self) -> Result<(), ExportError> {
        self.params().map(|_| ())
    }

    /// The flat parameter vector (NetworkShape order), after [`validate`](Self::validate)'s
    /// checks.
    pub fn params(&self) -> Result<Vec<f64>, ExportError> {
        if self.format != WEIGHTS_FORMAT {
            return Err(ExportError::Format {
                found: self.format.clone(),
            });
        }
        if self.version != WEIGHTS_VERSION {
            return Err(ExportError::Version {
                found: self.version,
            });
        }
        let infos = tensor_infos(&self.header)?;
        if self.tensors.len() != infos.len() {
            return Err(ExportError::TensorCount {
                expected: infos.len(),
                found: self.tensors.len(),
            });
        }
        // Reserve what the file holds, never what its header claims (a hostile header
        // is refused by the limits in `tensor_infos`, but the data is the bound).
        let present = self
            .tensors
            .iter()
            .fold(0usize, |acc, t| acc.saturating_add(t.data.len()));
        let mut params = Vec::with_capacity(present.min(self.header.payload.len as usize));
        for (index, (info, tensor)) in infos.iter().zip(&self.tensors).enumerate() {
            let name = info.name.to_string();
            if tensor.name != name {
                return Err(ExportError::TensorName {
                    index,
                    expected: name,
                    found: tensor.name.clone(),
                });
            }
            let shape = json_shape(info);
            if tensor.shape != shape {
                return Err(ExportError::TensorShape {
                    name,
                    expected: shape,
                    found: tensor.shape.clone(),
                });
            }
            if tensor.data.len() != info.len() {
                return Err(ExportError::TensorLength {
                    name,
                    expected: info.len(),
                    found: tensor.data.len(),
                });
            }
            params.extend_from_slice(&tensor.data);
        }
        check_params(&self.header, &params)?;
        Ok(params)
    }

    /// Parses and validates `weights.json` text: the format and version first, then the
    /// header of that version (version 1 upgraded to version 2), then the tensors.
    pub fn from_json(text: &str) -> Result<Self, ExportError> {
        /// The file before its header is read (the header's layout depends on the
        /// version).
        #[derive(Deserialize)]
        struct Raw {
            format: String,
            version: u32,
            header: serde_json::Value,
            tensors: Vec<TensorData>,
        }
        let raw: Raw = serde_json::from_str(text)?;
        if raw.format != WEIGHTS_FORMAT {
            return Err(ExportError::Format { found: raw.format });
        }
        let header = match raw.version {
            1 => serde_json::from_value::<HeaderV1>(raw.header)?.upgrade()?,
            WEIGHTS_VERSION => serde_json::from_value::<BlobHeader>(raw.header)?,
            found => return Err(ExportError::Version { found }),
        };
        let file = Self {
            format: raw.format,
            version: WEIGHTS_VERSION,
            header,
            tensors: raw.tensors,
        };
        file.validate()?;
        Ok(file)
    }

    /// The JSON text: the header pretty-printed, each tensor on one line (its data
    /// compact), a final newline. Any JSON reader accepts it; floats are shortest
    /// round-trip.
    pub fn to_json(&self) -> Result<String, ExportError> {
        let header = serde_json::to_string_pretty(&self.header)?;
        let mut out = String::new();
        out.push_str("{\n");
        let _ = writeln!(
            out,
            "  \"format\": {},",
            serde_json::to_string(&self.format)?
        );
        let _ = writeln!(out, "  \"version\": {},", self.version);
        let _ = writeln!(out, "  \"header\": {},", header.replace('\n', "\n  "));
        out.push_str("  \"tensors\": [");
        for (i, t) in self.tensors.iter().enumerate() {
            out.push_str(if i == 0 { "\n" } else { ",\n" });
            let _ = write!(
                out,
                "    {{\"name\": {}, \"shape\": {}, \"data\": {}}}",
                serde_json::to_string(&t.name)?,
                serde_json::to_string(&t.shape)?,
                serde_json::to_string(&t.data)?
            );
        }
        out.push_str("\n  ]\n}\n");
        Ok(out)
    }
}

/// `weights.json` text for `header` and `params`.
pub fn weights_to_json(header: &BlobHeader, params: &[f64]) -> Result<String, ExportError> {
    WeightsFile::new(header, params)?.to_json()
}

/// The header and the flat parameter vector from `weights.json` text, validated, its
/// problem one this program knows ([`header_problem`]).
pub fn weights_from_json(text: &str) -> Result<(BlobHeader, Vec<f64>), ExportError> {
    let file = WeightsFile::from_json(text)?;
    header_problem(&file.header)?;
    let params = file.params()?;
    Ok((file.header, params))
}

/// The problem of a header's record (built in, or registered with
/// [`host_support::problems::register`]), checked against the header (n, m, bounds): a
/// record of another problem is refused with its id and name
/// ([`BlobError::UnknownProblem`]), a constant outside its domain with its name and
/// domain ([`BlobError::Constant`]).
pub fn header_problem(header: &BlobHeader) -> Result<HostProblem<f64>, ExportError> {
    Ok(header.read_problem()?)
}

/// Rounds the parameters to f32 (to nearest), rejecting non-finite values and values
/// that overflow f32.
pub fn params_to_f32(params: &[f64]) -> Result<Vec<f32>, ExportError> {
    params
        .iter()
        .enumerate()
        .map(|(index, &value)| {
            let x = value as f32;
            if !value.is_finite() {
                Err(ExportError::NonFinite {
                    index,
                    tensor: String::new(),
                })
            } else if !x.is_finite() {
                Err(ExportError::F32Overflow { index, value })
            } else {
                Ok(x)
            }
        })
        .collect()
}

/// A blob for `header` and the f64 parameters (rounded to f32, then stored in the
/// header's element type: `header.clone().with_element(e)` chooses it).
pub fn write_blob(header: &BlobHeader, params: &[f64]) -> Result<Vec<u8>, ExportError> {
    let infos = check_params(header, params)?;
    // Issue 25: an f16 export of 1e300 said "does not fit in f32", and one of 1e5 named
    // neither the value nor its tensor. 65520 and beyond round to infinity in f16 (NaN is refused above).
    if header.payload.element == blob::ElementType::F16Le {
        if let Some(index) = params.iter().position(|v| v.abs() >= 65520.0) {
            let tensor = infos
                .iter()
                .find(|t| t.range().contains(&index))
                .map(|t| t.name.to_string())
                .unwrap_or_default();
            return Err(ExportError::F16Overflow {
                index,
                tensor,
                value: params[index],
            });
        }
    }
    let weights = params_to_f32(params)?;
    Ok(blob::encode(header, &weights)?)
}

/// Decodes a blob (any alignment) of a built-in problem into its header and its weights
/// widened to f64.
pub fn read_blob(bytes: &[u8]) -> Result<(BlobHeader, Vec<f64>), ExportError> {
    let blob = Blob::decode(bytes)?;
    header_problem(blob.header())?;
    let params = blob.weight_iter().map(f64::from).collect();
    Ok((blob.into_header(), params))
}

/// `weights.json` text for a blob's header and weights (exact: f32 values widened).
pub fn blob_to_json(bytes: &[u8]) -> Result<String, ExportError> {
    let (header, params) = read_blob(bytes)?;
    weights_to_json(&header, &params)
}

/// A blob from `weights.json` text.
pub fn json_to_blob(text: &str) -> Result<Vec<u8>, ExportError> {
    let (header, params) = weights_from_json(text)?;
    write_blob(&header, &params)
}

/// Writes `weights.json` atomically.
pub fn save_weights_json(
    path: &Path,
    header: &BlobHeader,
    params: &[f64],
) -> Result<(), ExportError> {
    let text = weights_to_json(header, params)?;
    Ok(write_atomic(path, text.as_bytes())?)
}

/// Reads and validates `weights.json`.
pub fn load_weights_json(path: &Path) -> Result<(BlobHeader, Vec<f64>), ExportError> {
    // At most 32 bytes per parameter of the largest network (`limits::PARAMS`) and 1 MiB
    // for the header: a larger file is refused before it is read (issue 25 item 15).
    let max = (controller_core::limits::PARAMS.max as u64) * 32 + (1 << 20);
    let read = |source| ExportError::Read {
        path: path.to_path_buf(),
        source,
    };
    let bytes = host_support::guard::read_limited(path, max, "weights.json the limits allow")
        .map_err(read)?;
    // A blob where weights.json goes said "invalid utf-8 sequence"; say what it is.
    if bytes.starts_with(&controller_core::blob::MAGIC) {
        return Err(read(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "this is a controller blob, not a weights.json: pass the DIR/weights.json of the training run (a blob keeps f32, f16 or int8 weights only; `export --blob` reads one)",
        )));
    }
    let text = String::from_utf8(bytes)
        .map_err(|e| read(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    weights_from_json(&text)
}

/// Writes a blob atomically.
pub fn save_blob(path: &Path, header: &BlobHeader, params: &[f64]) -> Result<(), ExportError> {
    let bytes = write_blob(header, params)?;
    Ok(write_atomic(path, &bytes)?)
}

/// Reads a blob file into 4-byte aligned memory, ready for `Controller::from_blob`
/// (not decoded yet).
pub fn load_blob_file(path: &Path) -> Result<AlignedBytes, ExportError> {
    let bytes = host_support::guard::read_limited(
        path,
        host_support::guard::MAX_BLOB_FILE_BYTES,
        "blob the format allows",
    )
    .map_err(|source| ExportError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(AlignedBytes::from(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller_core::blob::{GradientMode, Provenance};
    use controller_core::{Bicycles, FixedPointSettings, NetworkShape, ProblemModel, Quadrotor};

    fn header(problem: ProblemModel<f64>, width: usize, depth: usize, rank: usize) -> BlobHeader {
        let n = controller_core::Problem::<f64>::state_dim(&problem);
        BlobHeader::new(
            problem,
            NetworkShape {
                input_dim: n + 1,
                width,
                depth,
                rank,
            },
            FixedPointSettings::bicycles(),
            Provenance {
                seed: 9,
                epochs: 3,
                mode: GradientMode::Unrolled { k: 7 },
                final_loss: 1.25,
            },
        )
        .unwrap()
    }

    /// Deterministic parameters with awkward f64 values (not representable in f32).
    fn params(n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| ((i as f64 * 0.618_033_988_749_894_9).fract() - 0.5) * 1.0e-1 / 3.0)
            .collect()
    }

    fn quad() -> BlobHeader {
        header(ProblemModel::Quadrotor(Quadrotor::default()), 5, 3, 2)
    }

    #[test]
    fn json_round_trip_is_exact() {
        for h in [
            quad(),
            header(ProblemModel::Bicycles(Bicycles::new(2)), 3, 1, 1),
        ] {
            let p = params(h.payload.len as usize);
            let text = weights_to_json(&h, &p).unwrap();
            let (h2, p2) = weights_from_json(&text).unwrap();
            assert_eq!(h2, h);
            assert_eq!(
                p2.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                p.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
            );
            // Any JSON reader sees the documented structure.
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            assert_eq!(v["format"], "jfb-weights");
            assert_eq!(v["version"], 2);
            let names: Vec<_> = v["tensors"]
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t["name"].as_str().unwrap().to_owned())
                .collect();
            let depth = h.network.depth;
            let mut expected = vec![];
            for l in 0..depth {
                expected.push(format!("K{l}"));
                expected.push(format!("b{l}"));
            }
            expected.extend(["w", "A", "c", "b"].map(String::from));
            assert_eq!(names, expected);
            assert_eq!(
                v["tensors"][0]["shape"],
                serde_json::json!([h.network.width, h.network.input_dim])
            );
            assert_eq!(v["tensors"][0]["data"][1].as_f64().unwrap(), p[1]);
            let last = v["tensors"].as_array().unwrap().last().unwrap().clone();
            assert_eq!(last["shape"], serde_json::json!([1]));
        }
    }

    #[test]
    fn blob_round_trip_rounds_to_f32() {
        let h = quad();
        let p = params(h.payload.len as usize);
        let bytes = write_blob(&h, &p).unwrap();
        let (h2, p2) = read_blob(&bytes).unwrap();
        assert_eq!(h2, h);
        for (a, b) in p.iter().zip(&p2) {
            assert_eq!(*b, f64::from(*a as f32));
        }
        // blob → JSON → blob is the identity on bytes.
        let json = blob_to_json(&bytes).unwrap();
        assert_eq!(json_to_blob(&json).unwrap(), bytes);
        // An unaligned copy still decodes (read_blob does not need alignment).
        let mut shifted = vec![0u8];
        shifted.extend_from_slice(&bytes);
        assert_eq!(read_blob(&shifted[1..]).unwrap().1, p2);
    }

    fn edit(text: &str, f: impl FnOnce(&mut serde_json::Value)) -> String {
        let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
        f(&mut v);
        serde_json::to_string(&v).unwrap()
    }

    #[test]
    fn reading_rejects_each_malformation() {
        let h = quad();
        let p = params(h.payload.len as usize);
        let text = weights_to_json(&h, &p).unwrap();
        let err = |t: String| weights_from_json(&t).unwrap_err();

        assert!(matches!(err("{".into()), ExportError::Json(_)));
        assert!(matches!(
            err(edit(&text, |v| v["format"] = "npz".into())),
            ExportError::Format { .. }
        ));
        assert!(matches!(
            err(edit(&text, |v| v["version"] = 3.into())),
            ExportError::Version { found: 3 }
        ));
        // A version-2 header under version 1 is not a version-1 header.
        assert!(matches!(
            err(edit(&text, |v| v["version"] = 1.into())),
            ExportError::Json(_)
        ));
        // A constant out of its domain, named; a problem that is not built in, named.
        let e = err(edit(&text, |v| {
            v["header"]["problem"]["constants"]["mass"] = (-1.0).into()
        }));
        assert!(
            matches!(e, ExportError::Blob(BlobError::Constant(_))),
            "{e}"
        );
        assert!(e.to_string().contains("`mass`"), "{e}");
        let e = err(edit(&text, |v| {
            v["header"]["problem"]["id"] = 4242.into();
            v["header"]["problem"]["name"] = "unicycle".into();
        }));
        assert!(
            matches!(
                e,
                ExportError::Blob(BlobError::UnknownProblem { id: 4242, .. })
            ),
            "{e}"
        );
        assert!(e.to_string().contains("unicycle (id 4242)"), "{e}");
        assert!(matches!(
            err(edit(&text, |v| v["header"]["solver"]["step_size"] =
                (-1.0).into())),
            ExportError::Blob(BlobError::InvalidHeader { .. } | BlobError::Limit(_))
        ));
        assert!(matches!(
            err(edit(&text, |v| {
                v["tensors"].as_array_mut().unwrap().pop();
            })),
            ExportError::TensorCount { .. }
        ));
        assert!(matches!(
            err(edit(&text, |v| v["tensors"][1]["name"] = "K1".into())),
            ExportError::TensorName { index: 1, .. }
        ));
        assert!(matches!(
            err(edit(&text, |v| v["tensors"][0]["shape"] =
                serde_json::json!([13, 5]))),
            ExportError::TensorShape { .. }
        ));
        assert!(matches!(
            err(edit(&text, |v| {
                v["tensors"][2]["data"]
                    .as_array_mut()
                    .unwrap()
                    .push(0.5.into());
            })),
            ExportError::TensorLength { .. }
        ));
        // NaN cannot be written in JSON; null is a type error, 1e999 is out of range.
        assert!(matches!(
            err(edit(&text, |v| v["tensors"][0]["data"][3] =
                serde_json::Value::Null)),
            ExportError::Json(_)
        ));
        assert!(matches!(
            err(text.replacen("\"data\": [", "\"data\": [1e999, ", 1)),
            ExportError::Json(_) | ExportError::TensorLength { .. }
        ));
    }

    /// The committed version-1 `weights.json` fixtures read as their version-2 twins:
    /// the same header and the same parameters, bit for bit.
    #[test]
    fn version_1_weights_json_reads_as_its_version_2_twin() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures");
        for name in ["quadrotor_w8", "bicycles3_w8", "tiny_bicycle"] {
            let file = format!("{name}.weights.json");
            let old = load_weights_json(&dir.join("v1").join(&file)).unwrap();
            let new = load_weights_json(&dir.join(&file)).unwrap();
            assert_eq!(old.0, new.0, "{name}");
            let bits = |p: &[f64]| p.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&old.1), bits(&new.1), "{name}");
            // Written again, a version-1 file becomes the version-2 file.
            let text = std::fs::read_to_string(dir.join(&file)).unwrap();
            assert_eq!(weights_to_json(&old.0, &old.1).unwrap(), text, "{name}");
        }
    }

    #[test]
    fn writing_rejects_bad_parameters() {
        let h = quad();
        let mut p = params(h.payload.len as usize);
        assert!(matches!(
            weights_to_json(&h, &p[1..]),
            Err(ExportError::ParamCount { .. })
        ));
        p[h.network.width * h.network.input_dim] = f64::NAN; // first entry of b0
        match weights_to_json(&h, &p) {
            Err(ExportError::NonFinite { tensor, .. }) => assert_eq!(tensor, "b0"),
            other => panic!("{other:?}"),
        }
        p[h.network.width * h.network.input_dim] = 1e300;
        assert!(matches!(
            write_blob(&h, &p),
            Err(ExportError::F32Overflow { .. })
        ));
        // Issue 25 (minor): an f16 export of 1e300 said "does not fit in f32".
        let f16 = h.clone().with_element(blob::ElementType::F16Le);
        match write_blob(&f16, &p) {
            Err(e @ ExportError::F16Overflow { .. }) => {
                assert!(
                    e.to_string().contains("(b0) = 1e300 does not fit in f16"),
                    "{e}"
                )
            }
            other => panic!("{other:?}"),
        }
        p[h.network.width * h.network.input_dim] = 65519.0; // rounds to 65504
        assert!(write_blob(&f16, &p).is_ok());
        p[h.network.width * h.network.input_dim] = -65520.0;
        assert!(matches!(
            write_blob(&f16, &p),
            Err(ExportError::F16Overflow { .. })
        ));
    }

    #[test]
    fn files_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let h = quad();
        let p = params(h.payload.len as usize);
        let json = dir.path().join("weights.json");
        let blob_path = dir.path().join("controller.blob");
        save_weights_json(&json, &h, &p).unwrap();
        save_blob(&blob_path, &h, &p).unwrap();
        assert_eq!(load_weights_json(&json).unwrap(), (h.clone(), p));
        let bytes = load_blob_file(&blob_path).unwrap();
        assert_eq!(bytes.as_ptr() as usize % 4, 0);
        let blob = Blob::decode(&bytes).unwrap();
        assert_eq!(blob.weights().unwrap().len(), h.payload.len as usize);
        assert!(matches!(
            load_blob_file(&dir.path().join("missing.blob")),
            Err(ExportError::Read { .. })
        ));
    }
}
