//! Serde helpers for f64 values that may be non-finite (a diverged loss, a NaN gradient).
//!
//! JSON has no NaN or infinity and `serde_json` writes them as `null`, which cannot be read
//! back into an `f64`. These helpers write finite values as ordinary JSON numbers (exact
//! with `float_roundtrip`) and non-finite ones as the strings `"NaN"`, `"inf"` and
//! `"-inf"`; reading accepts numbers, those strings, and `null` as NaN.
//!
//! Use as `#[serde(with = "float_serde")]` on `f64`, `float_serde::option` on
//! `Option<f64>` (where `null` means `None`), and `float_serde::vec` on `Vec<f64>`.

use std::fmt;

use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An f64 with the extended encoding, for use inside containers.
#[derive(Clone, Copy, Debug)]
struct Ext(f64);

impl Serialize for Ext {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let v = self.0;
        if v.is_finite() {
            s.serialize_f64(v)
        } else if v.is_nan() {
            s.serialize_str("NaN")
        } else if v > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }
}

struct ExtVisitor;

impl Visitor<'_> for ExtVisitor {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number, \"NaN\", \"inf\" or \"-inf\"")
    }
    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }
    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }
    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        match v {
            "NaN" | "nan" => Ok(f64::NAN),
            "inf" | "+inf" | "Infinity" => Ok(f64::INFINITY),
            "-inf" | "-Infinity" => Ok(f64::NEG_INFINITY),
            other => Err(E::invalid_value(de::Unexpected::Str(other), &self)),
        }
    }
    fn visit_unit<E: de::Error>(self) -> Result<f64, E> {
        Ok(f64::NAN)
    }
}

impl<'de> Deserialize<'de> for Ext {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(ExtVisitor).map(Ext)
    }
}

/// Serializes one f64 (finite as a number, otherwise as a string).
pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    Ext(*v).serialize(s)
}

/// Deserializes one f64 written by [`serialize`] (or by plain serde_json).
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ext::deserialize(d).map(|e| e.0)
}

/// The same encoding for `Option<f64>`; `None` is `null`.
pub mod option {
    use super::Ext;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// Serializes `None` as `null`, `Some(v)` like [`super::serialize`].
    pub fn serialize<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
        v.map(Ext).serialize(s)
    }

    /// Deserializes `null` as `None`, anything else like [`super::deserialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
        Ok(Option::<Ext>::deserialize(d)?.map(|e| e.0))
    }
}

/// The same encoding for `Vec<f64>`, element by element.
pub mod vec {
    use super::{Ext, SeqAccess, SerializeSeq, Visitor};
    use serde::{Deserializer, Serializer};
    use std::fmt;

    /// Serializes a sequence of f64.
    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(v.len()))?;
        for &x in v {
            seq.serialize_element(&Ext(x))?;
        }
        seq.end()
    }

    struct VecVisitor;

    impl<'de> Visitor<'de> for VecVisitor {
        type Value = Vec<f64>;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("an array of numbers")
        }
        fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f64>, A::Error> {
            // Cap the pre-allocation: the size hint comes from the file.
            let mut out = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
            while let Some(Ext(x)) = seq.next_element::<Ext>()? {
                out.push(x);
            }
            Ok(out)
        }
    }

    /// Deserializes a sequence of f64.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        d.deserialize_seq(VecVisitor)
    }
}
