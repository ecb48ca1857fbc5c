//! A problem's identity in a blob: the [`ProblemRecord`] (an id, a name and the
//! problem's named constants) and [`RecordedProblem`], the trait a problem type
//! implements to be written into a record and read back from one.
//!
//! The blob (format version 2) stores no problem type of its own. It stores a record
//!
//! ```text
//! ProblemRecord { id: 0, name: "quadrotor", constants: { mass: 0.5, gravity: 1.0, … } }
//! ```
//!
//! and whoever loads the blob names the problem type it expects: a controller compiled
//! for `MyProblem<f32>` reads the record with [`FromRecord::from_record`], which
//! refuses another id ([`RecordError::ProblemMismatch`]), a missing, unknown or
//! duplicated constant, and a constant outside its domain ([`RecordError::Constant`],
//! naming the constant and its domain). Tools that load a blob of any built-in problem
//! use [`ProblemModel::from_record`](crate::ProblemModel::from_record), which names the
//! blob's id and name when it does not know them ([`RecordError::UnknownProblem`]).
//! Each becomes the [`BlobError`](crate::BlobError) variant of the same name.
//!
//! This module sits below `models` and `blob` (both use it; it uses neither).
//!
//! So a new problem is a type in the user's own crate: `impl RecordedProblem` gives it
//! an id, a name and a table of constants ([`ConstantSpec`]: name, default, domain,
//! meaning), and the blob format does not change.
//!
//! Ids below [`USER_ID_START`] belong to this workspace (0 the quadrotor, 1 the
//! bicycles, as the variants of format version 1); a user's problem takes an id of its
//! own at or above it.
//!
//! ```
//! use controller_core::record::{FromRecord, ProblemRecord, RecordedProblem};
//! use controller_core::Quadrotor;
//!
//! let q = Quadrotor::<f64> { mass: 0.6, ..Quadrotor::default() };
//! let record: ProblemRecord = q.to_record()?;
//! assert_eq!((record.id, record.name.as_str()), (0, "quadrotor"));
//! assert_eq!(record.get("mass"), Some(0.6));
//!
//! // The controller reads it back in its own scalar type.
//! let q32 = Quadrotor::<f32>::from_record(&record)?;
//! assert_eq!(q32.mass, 0.6f32);
//! # Ok::<(), controller_core::record::RecordError>(())
//! ```

use core::fmt;

use serde::de::{self, MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::limits::Limit;
use crate::problem::Problem;
use crate::scalar::Real;

/// The longest name of a problem or a constant, in bytes.
pub const MAX_NAME_LEN: usize = 32;
/// The most constants a record holds.
pub const MAX_CONSTANTS: usize = 48;
/// The first problem id that is free for problems outside this workspace (ids below it
/// are reserved: 0 the quadrotor, 1 the bicycles).
pub const USER_ID_START: u32 = 1024;

// ---------------------------------------------------------------------------------------
// Names
// ---------------------------------------------------------------------------------------

/// A short name (a problem's or a constant's): 1 to [`MAX_NAME_LEN`] bytes of ASCII
/// letters, digits, `_`, `-` and `.`.
///
/// Stored inline (no allocation, `Copy`), so that an error can carry the name a blob
/// gave. The character set keeps hostile names from putting control characters or
/// terminal escapes into messages.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Name {
    len: u8,
    bytes: [u8; MAX_NAME_LEN],
}

/// Why a string is not a [`Name`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NameError {
    /// The empty string.
    Empty,
    /// Longer than [`MAX_NAME_LEN`] bytes.
    TooLong,
    /// A byte outside ASCII letters, digits, `_`, `-` and `.`.
    InvalidCharacter,
}

impl fmt::Display for NameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Empty => "a name must not be empty",
            Self::TooLong => "a name has at most 32 bytes",
            Self::InvalidCharacter => "a name consists of ASCII letters, digits, '_', '-' and '.'",
        })
    }
}

impl Name {
    /// `s` as a name, or why it is not one.
    pub fn new(s: &str) -> Result<Self, NameError> {
        Self::from_bytes(s.as_bytes())
    }

    /// `src` as a name, or why it is not one: the same rule as [`Name::new`] on bytes
    /// (a name is ASCII, so it needs no UTF-8 check first).
    pub fn from_bytes(src: &[u8]) -> Result<Self, NameError> {
        if src.is_empty() {
            return Err(NameError::Empty);
        }
        let mut bytes = [0u8; MAX_NAME_LEN];
        let slots = bytes.get_mut(..src.len()).ok_or(NameError::TooLong)?;
        for (slot, &b) in slots.iter_mut().zip(src) {
            if !(b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.') {
                return Err(NameError::InvalidCharacter);
            }
            *slot = b;
        }
        Ok(Self {
            // At most MAX_NAME_LEN = 32.
            len: src.len() as u8,
            bytes,
        })
    }

    /// The name's bytes (ASCII).
    pub fn as_bytes(&self) -> &[u8] {
        self.bytes.get(..usize::from(self.len)).unwrap_or(&[])
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        // Only ASCII bytes are ever stored (checked by `new`), so this cannot fail.
        self.bytes
            .get(..usize::from(self.len))
            .and_then(|b| core::str::from_utf8(b).ok())
            .unwrap_or("")
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl PartialEq<str> for Name {
    fn eq(&self, other: &str) -> bool {
        // Bytewise: the same answer as comparing texts, with no UTF-8 check.
        self.as_bytes() == other.as_bytes()
    }
}

impl Serialize for Name {
    fn serialize<Z: Serializer>(&self, serializer: Z) -> Result<Z::Ok, Z::Error> {
        serializer.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for Name {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct NameVisitor;
        impl Visitor<'_> for NameVisitor {
            type Value = Name;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a name of 1 to 32 ASCII letters, digits, '_', '-' or '.'")
            }
            fn visit_str<E: de::Error>(self, v: &str) -> Result<Name, E> {
                Name::new(v).map_err(E::custom)
            }
            fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Name, E> {
                Name::from_bytes(v).map_err(E::custom)
            }
        }
        // As bytes: postcard encodes a string and a byte string alike (a length, then
        // the bytes), and reading bytes skips the UTF-8 check that the ASCII rule makes
        // redundant (and its code and table in firmware). Self-describing formats hand
        // a string to `visit_str` or its bytes to `visit_bytes`.
        deserializer.deserialize_bytes(NameVisitor)
    }
}

// ---------------------------------------------------------------------------------------
// The record
// ---------------------------------------------------------------------------------------

/// One named constant of a problem, in f64.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constant {
    /// The constant's name (the [`ConstantSpec::name`] of its problem).
    pub name: Name,
    /// Its value. Integer constants (counts) are stored as exact f64 integers.
    pub value: f64,
}

/// The constants of a record, with unique names, kept in name order (bytewise) so that
/// a record has one encoding whatever order its constants were given in; serialized
/// as a map from name to value (postcard: a length, then name and f64 pairs; JSON: an
/// object).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Constants(heapless::Vec<Constant, MAX_CONSTANTS>);

impl Constants {
    /// No constants.
    pub const fn new() -> Self {
        Self(heapless::Vec::new())
    }

    /// Adds a constant at its place in name order; [`RecordFault::Duplicate`] if the
    /// name is already present, [`RecordFault::TooMany`] beyond [`MAX_CONSTANTS`].
    pub fn push(&mut self, name: Name, value: f64) -> Result<(), RecordFault> {
        let at = match self.position(name.as_bytes()) {
            Ok(_) => return Err(RecordFault::Duplicate),
            Err(at) => at,
        };
        self.0
            .push(Constant { name, value })
            .map_err(|_| RecordFault::TooMany)?;
        // Into its place by swaps: records arrive in name order (then there is none),
        // and `Vec::insert`'s memmove would cost firmware more flash than this loop.
        for j in (at + 1..self.0.len()).rev() {
            self.0.swap(j - 1, j);
        }
        Ok(())
    }

    /// Where `name` is (`Ok`) or would go (`Err`) in name order.
    fn position(&self, name: &[u8]) -> Result<usize, usize> {
        self.0.binary_search_by(|c| c.name.as_bytes().cmp(name))
    }

    /// The value of the constant called `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        let at = self.position(name.as_bytes()).ok()?;
        self.0.get(at).map(|c| c.value)
    }

    /// The constants in name order.
    pub fn iter(&self) -> core::slice::Iter<'_, Constant> {
        self.0.iter()
    }

    /// How many constants there are.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// `true` when there are none.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Sets an existing constant's value (for scaling one in a simulation); `false` if
    /// there is no constant called `name`.
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        match self
            .position(name.as_bytes())
            .ok()
            .and_then(|at| self.0.get_mut(at))
        {
            Some(c) => {
                c.value = value;
                true
            }
            None => false,
        }
    }
}

impl<'a> IntoIterator for &'a Constants {
    type Item = &'a Constant;
    type IntoIter = core::slice::Iter<'a, Constant>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

impl Serialize for Constants {
    fn serialize<Z: Serializer>(&self, serializer: Z) -> Result<Z::Ok, Z::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for c in &self.0 {
            map.serialize_entry(&c.name, &c.value)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Constants {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ConstantsVisitor;
        impl<'de> Visitor<'de> for ConstantsVisitor {
            type Value = Constants;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a map of at most 48 constants, name to number")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Constants, A::Error> {
                let mut out = Constants::new();
                // Bounded by MAX_CONSTANTS: a hostile length is refused at the first
                // entry beyond it, before more input is read.
                while let Some((name, value)) = map.next_entry::<Name, f64>()? {
                    out.push(name, value).map_err(|fault| {
                        de::Error::custom(format_args!("constant `{name}` {fault}"))
                    })?;
                }
                Ok(out)
            }
        }
        deserializer.deserialize_map(ConstantsVisitor)
    }
}

/// A problem's identity and constants, as a blob (format version 2) and `weights.json`
/// store them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProblemRecord {
    /// The problem's id ([`RecordedProblem::ID`]).
    pub id: u32,
    /// The problem's name ([`RecordedProblem::NAME`]).
    pub name: Name,
    /// Every constant of the problem, by name.
    pub constants: Constants,
}

impl ProblemRecord {
    /// The value of the constant called `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.constants.get(name)
    }

    /// Leaves out every constant at the value its absence stands for
    /// ([`ConstantSpec::absent`] of `specs`), as [`RecordedProblem::to_record`] writes
    /// none: one problem, one record, whether it was built from a typed problem, from
    /// defaults or from a constants file.
    pub fn omit_absent(&mut self, specs: &[ConstantSpec]) {
        self.constants.0.retain(|c| {
            let absent = specs
                .iter()
                .find(|s| c.name == *s.name)
                .and_then(|s| s.absent);
            absent != Some(c.value)
        });
    }

    /// The checks that need no knowledge of the problem: every value finite (names are
    /// unique and well formed by construction).
    pub fn validate(&self) -> Result<(), RecordError> {
        match self.constants.iter().find(|c| !c.value.is_finite()) {
            Some(c) => Err(self.fault(c.name, c.value, RecordFault::NotFinite)),
            None => Ok(()),
        }
    }

    fn fault(&self, name: Name, value: f64, fault: RecordFault) -> RecordError {
        RecordError::Constant(ConstantError {
            constant: name,
            value,
            fault,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Constants of a problem type: their table and their errors
// ---------------------------------------------------------------------------------------

/// What kind of number a constant is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConstantKind {
    /// A real number.
    Real,
    /// A whole number (a count such as N or nt), stored as an exact f64.
    Count,
}

/// One constant of a problem type: its name, meaning, default and domain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantSpec {
    /// The name in records, constants files and `--help` (a valid [`Name`]).
    pub name: &'static str,
    /// What it means, with its symbol and unit.
    pub doc: &'static str,
    /// The default value.
    pub default: f64,
    /// Real or count.
    pub kind: ConstantKind,
    /// The accepted values: finite and in `[domain.min, domain.max]` (the limit's reason
    /// says why).
    pub domain: Limit,
    /// For a constant added to a problem after blobs of it were written: the value a
    /// record without the constant stands for. A record may then omit the constant, and
    /// [`RecordedProblem::to_record`] omits it when the problem has exactly this value,
    /// so the records (and blobs) of problems that do not use the new constant keep
    /// their bytes, and old blobs decode to the problem they were written for. `None`
    /// (every constant of [`real`](Self::real) and [`count`](Self::count)): the
    /// constant is required.
    pub absent: Option<f64>,
}

impl ConstantSpec {
    /// A real constant.
    pub const fn real(name: &'static str, doc: &'static str, default: f64, domain: Limit) -> Self {
        Self {
            name,
            doc,
            default,
            kind: ConstantKind::Real,
            domain,
            absent: None,
        }
    }

    /// A count.
    pub const fn count(name: &'static str, doc: &'static str, default: f64, domain: Limit) -> Self {
        Self {
            name,
            doc,
            default,
            kind: ConstantKind::Count,
            domain,
            absent: None,
        }
    }

    /// The same constant, optional in records: a record without it stands for `value`,
    /// and a problem with exactly `value` writes none ([`absent`](Self::absent)).
    pub const fn absent_means(self, value: f64) -> Self {
        Self {
            absent: Some(value),
            ..self
        }
    }

    /// Checks `value` against the kind and the domain.
    pub fn check(&'static self, value: f64) -> Result<(), RecordFault> {
        if !value.is_finite() {
            return Err(RecordFault::NotFinite);
        }
        if !self.domain.contains(value) {
            return Err(RecordFault::Domain(&self.domain));
        }
        if self.kind == ConstantKind::Count && value != libm::trunc(value) {
            return Err(RecordFault::NotACount);
        }
        Ok(())
    }
}

/// What is wrong with one constant of a record.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RecordFault {
    /// The problem has this constant, the record does not.
    Missing,
    /// The record has a constant the problem does not know.
    Unknown,
    /// The name appears twice.
    Duplicate,
    /// More than [`MAX_CONSTANTS`] constants.
    TooMany,
    /// NaN or ±∞.
    NotFinite,
    /// Outside the constant's domain (the limit, with its reason).
    Domain(&'static Limit),
    /// A count that is not a whole number.
    NotACount,
}

impl fmt::Display for RecordFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Missing => f.write_str("is missing"),
            Self::Unknown => f.write_str("is not a constant of this problem"),
            Self::Duplicate => f.write_str("appears twice"),
            Self::TooMany => write!(f, "is beyond the {MAX_CONSTANTS} constants a record holds"),
            Self::NotFinite => f.write_str("is not finite"),
            Self::Domain(l) => {
                write!(
                    f,
                    "is outside its domain [{:e}, {:e}] ({}: {})",
                    l.min, l.max, l.what, l.reason
                )
            }
            Self::NotACount => f.write_str("must be a whole number"),
        }
    }
}

/// A constant of a problem record that cannot be used, with its name
/// ([`RecordError::Constant`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstantError {
    /// The constant.
    pub constant: Name,
    /// Its value (NaN when missing).
    pub value: f64,
    /// What is wrong.
    pub fault: RecordFault,
}

impl fmt::Display for ConstantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.fault {
            RecordFault::Missing | RecordFault::Unknown | RecordFault::Duplicate => {
                write!(f, "problem constant `{}` {}", self.constant, self.fault)
            }
            _ => write!(
                f,
                "problem constant `{}` = {:e} {}",
                self.constant, self.value, self.fault
            ),
        }
    }
}

impl core::error::Error for ConstantError {}

/// The constants of a record, checked against a problem's [`ConstantSpec`] table: what
/// [`RecordedProblem::from_constants`] reads them from.
#[derive(Clone, Copy, Debug)]
pub struct ConstantValues<'r> {
    record: &'r ProblemRecord,
    specs: &'static [ConstantSpec],
}

impl ConstantValues<'_> {
    fn lookup(&self, name: &'static str) -> Result<f64, RecordError> {
        let absent = self
            .specs
            .iter()
            .find(|s| s.name == name)
            .and_then(|s| s.absent);
        self.record.get(name).or(absent).ok_or_else(|| {
            let constant = Name::new(name).unwrap_or(self.record.name);
            self.record.fault(constant, f64::NAN, RecordFault::Missing)
        })
    }

    /// A real constant converted to `S` (checked in f64 against its domain already).
    /// A value that is finite in f64 but overflows or vanishes in `S` is refused with
    /// the same [`RecordFault::Domain`].
    pub fn real<S: Real>(&self, name: &'static str) -> Result<S, RecordError> {
        let value = self.lookup(name)?;
        let converted = S::from_f64(value);
        match self.specs.iter().find(|s| s.name == name) {
            Some(spec) => spec.domain.check_real(converted).map_err(|_| {
                let constant = Name::new(name).unwrap_or(self.record.name);
                self.record
                    .fault(constant, value, RecordFault::Domain(&spec.domain))
            }),
            None => Ok(converted),
        }
    }

    /// A count (checked to be a whole number in its domain already).
    pub fn count(&self, name: &'static str) -> Result<usize, RecordError> {
        let value = self.lookup(name)?;
        // In its domain (at most 2^53 for any sane limit) and whole: exact.
        Ok(value as usize)
    }
}

// ---------------------------------------------------------------------------------------
// The trait
// ---------------------------------------------------------------------------------------

/// A problem type that a blob's [`ProblemRecord`] can name: an id, a name, and a table
/// of its constants.
///
/// It asks nothing of the mathematics: a type that also implements [`Problem`] is
/// [`FromRecord`] (what a controller and the tools load), and a model that brings only
/// its primal methods gets both through
/// [`Autodiff`](crate::autodiff::Autodiff), which forwards its model's record.
///
/// Implement [`ID`](Self::ID), [`NAME`](Self::NAME), [`CONSTANTS`](Self::CONSTANTS),
/// [`constant`](Self::constant) and [`from_constants`](Self::from_constants); the
/// record conversions ([`to_record`](Self::to_record), and
/// [`FromRecord::from_record`], implemented for every `RecordedProblem`) and every
/// check of the constants (present, known, unique, finite, in their domain, whole where
/// they are counts) come with the trait.
pub trait RecordedProblem<S: Real>: Sized {
    /// The problem's id in records; ids below [`USER_ID_START`] are this workspace's.
    const ID: u32;
    /// The problem's name (a valid [`Name`]).
    const NAME: &'static str;
    /// Every constant, in record order, with its default and domain.
    const CONSTANTS: &'static [ConstantSpec];
    /// The value of the constant called `name` (one of [`CONSTANTS`](Self::CONSTANTS))
    /// as f64; `None` for another name.
    fn constant(&self, name: &str) -> Option<f64>;

    /// The problem from constants that passed every check of [`ConstantSpec`], in the
    /// scalar `S` ([`ConstantValues::real`], [`ConstantValues::count`]).
    fn from_constants(constants: &ConstantValues<'_>) -> Result<Self, RecordError>;

    /// The record of this problem: its id, name and every constant of
    /// [`CONSTANTS`](Self::CONSTANTS), each checked against its domain.
    fn to_record(&self) -> Result<ProblemRecord, RecordError> {
        let name = problem_name::<S, Self>()?;
        let mut record = ProblemRecord {
            id: Self::ID,
            name,
            constants: Constants::new(),
        };
        for spec in Self::CONSTANTS {
            let constant = Name::new(spec.name).map_err(|_| invalid_spec())?;
            let value = self.constant(spec.name).unwrap_or(f64::NAN);
            if spec.absent == Some(value) {
                continue;
            }
            let fault = if self.constant(spec.name).is_none() {
                Err(RecordFault::Missing)
            } else {
                spec.check(value)
            };
            fault
                .and_then(|()| record.constants.push(constant, value))
                .map_err(|fault| record.fault(constant, value, fault))?;
        }
        Ok(record)
    }
}

fn invalid_spec() -> RecordError {
    RecordError::InvalidSpec
}

fn problem_name<S: Real, P: RecordedProblem<S>>() -> Result<Name, RecordError> {
    Name::new(P::NAME).map_err(|_| invalid_spec())
}

/// Checks a record's constants against a table: every constant known and in its
/// domain, every constant of the table present (but those with an
/// [`absent`](ConstantSpec::absent) value).
pub fn check_constants(
    record: &ProblemRecord,
    specs: &'static [ConstantSpec],
) -> Result<(), RecordError> {
    for c in &record.constants {
        let spec = specs
            .iter()
            .find(|s| c.name == *s.name)
            .ok_or(record.fault(c.name, c.value, RecordFault::Unknown))?;
        spec.check(c.value)
            .map_err(|fault| record.fault(c.name, c.value, fault))?;
    }
    for spec in specs {
        if record.get(spec.name).is_none() && spec.absent.is_none() {
            let constant = Name::new(spec.name).map_err(|_| invalid_spec())?;
            return Err(record.fault(constant, f64::NAN, RecordFault::Missing));
        }
    }
    Ok(())
}

/// Builds a problem type from a [`ProblemRecord`], rejecting another problem: what a
/// controller or a tool needs of the problem type it loads a blob into.
///
/// Every [`RecordedProblem`] is one (the implementation below: the id, then
/// every constant against its domain), and so is
/// [`ProblemModel`](crate::ProblemModel), which accepts either built-in problem.
pub trait FromRecord<S: Real>: Problem<S> + Sized {
    /// The problem the record describes, or why it cannot be this type.
    fn from_record(record: &ProblemRecord) -> Result<Self, RecordError>;
}

/// A [`RecordedProblem`] from its record: refuses another id or name
/// ([`RecordError::ProblemMismatch`]), and a missing, unknown, non-finite, out-of-domain
/// or fractional-count constant ([`RecordError::Constant`]); then
/// [`RecordedProblem::from_constants`] in the scalar `S`.
impl<S: Real, P: RecordedProblem<S> + Problem<S>> FromRecord<S> for P {
    fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
        let name = problem_name::<S, P>()?;
        if record.id != P::ID || record.name != name {
            return Err(RecordError::ProblemMismatch {
                expected: name,
                expected_id: P::ID,
                found: record.name,
                found_id: record.id,
            });
        }
        check_constants(record, P::CONSTANTS)?;
        P::from_constants(&ConstantValues {
            record,
            specs: P::CONSTANTS,
        })
    }
}

/// Why a [`ProblemRecord`] cannot be read into (or written from) a problem type.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RecordError {
    /// The record is for another problem than the type reading it.
    ProblemMismatch {
        /// The reading type's problem name.
        expected: Name,
        /// Its id.
        expected_id: u32,
        /// The record's problem name.
        found: Name,
        /// The record's problem id.
        found_id: u32,
    },
    /// The record's problem is none of those the reader knows.
    UnknownProblem {
        /// The record's problem id.
        id: u32,
        /// The record's problem name.
        name: Name,
    },
    /// A constant is missing, unknown, duplicated, non-finite or outside its domain.
    Constant(ConstantError),
    /// The problem type's own [`RecordedProblem::NAME`] or a [`ConstantSpec::name`] is
    /// not a valid [`Name`] (a fault of the problem type, not of the record).
    InvalidSpec,
}

impl fmt::Display for RecordError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ProblemMismatch {
                expected,
                expected_id,
                found,
                found_id,
            } => write!(
                f,
                "problem mismatch: built for problem {expected} (id {expected_id}), the record \
                 is for problem {found} (id {found_id})"
            ),
            Self::UnknownProblem { id, name } => {
                write!(f, "unknown problem {name} (id {id})")
            }
            Self::Constant(e) => write!(f, "{e}"),
            Self::InvalidSpec => f.write_str(
                "the problem type's NAME or a constant's name is not a valid record name \
                 (1 to 32 ASCII letters, digits, '_', '-' or '.')",
            ),
        }
    }
}

impl core::error::Error for RecordError {}

#[cfg(test)]
mod tests {
    use super::*;

    /// `omit_absent` drops a constant exactly at its absent value and keeps it at any
    /// other, and keeps every constant without an absent value.
    #[test]
    fn omit_absent_drops_only_constants_at_their_absent_value() {
        static SPECS: [ConstantSpec; 2] = [
            ConstantSpec::real("horizon", "T", 1.0, crate::limits::HORIZON),
            ConstantSpec::real("prior", "w", 0.0, crate::limits::NONNEGATIVE_CONSTANT)
                .absent_means(0.0),
        ];
        let record = |prior: f64| {
            let mut constants = Constants::new();
            constants.push(Name::new("horizon").unwrap(), 2.0).unwrap();
            constants.push(Name::new("prior").unwrap(), prior).unwrap();
            ProblemRecord {
                id: USER_ID_START,
                name: Name::new("p").unwrap(),
                constants,
            }
        };
        let mut at_absent = record(0.0);
        at_absent.omit_absent(&SPECS);
        assert_eq!(
            (at_absent.get("horizon"), at_absent.get("prior")),
            (Some(2.0), None)
        );
        let mut other = record(0.5);
        other.omit_absent(&SPECS);
        assert_eq!(other, record(0.5));
    }
}
