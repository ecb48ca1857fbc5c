//! [`Blob::decode`]: the checks in order, the blob read in place; [`AlignedBlob`] and
//! [`include_blob!`](crate::include_blob) for blobs compiled into firmware.

use super::crc::crc32;
use super::error::BlobError;
use super::format::ElementType;
#[cfg(feature = "v1")]
use super::format::OLDEST_FORMAT_VERSION;
use super::format::{
    CHECKSUM_LEN, FORMAT_VERSION, HEADER_OFFSET, MAGIC, MIN_BLOB_LEN, OLDEST_READ_VERSION,
    PAYLOAD_ALIGN,
};
use super::header::BlobHeader;
use super::payload;
#[cfg(feature = "v1")]
use super::v1::HeaderV1;
use crate::record::FromRecord;
use crate::value_net::{f16, Encoding, RowScaledI8};

/// A decoded, validated blob, borrowing its payload from the input bytes.
#[derive(Clone, Debug)]
pub struct Blob<'a> {
    header: BlobHeader,
    payload: &'a [u8],
    payload_offset: usize,
    version: u16,
}

/// Where the parts of a blob with a given header length lie.
struct Layout {
    payload_offset: usize,
    total: usize,
}

impl Layout {
    /// `header_end` = offset of the first byte after the postcard header.
    fn new(header_end: usize, payload_bytes: Option<usize>) -> Option<Self> {
        let payload_offset = header_end
            .div_ceil(PAYLOAD_ALIGN)
            .checked_mul(PAYLOAD_ALIGN)?;
        let total = payload_offset
            .checked_add(payload_bytes?)?
            .checked_add(CHECKSUM_LEN)?;
        Some(Self {
            payload_offset,
            total,
        })
    }
}

fn read_u32_le(bytes: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?))
}

/// A decoded header of either version, not yet validated.
// One value, on the stack of a decode: the size difference costs nothing that boxing
// (unavailable without alloc) would save.
#[allow(clippy::large_enum_variant)]
enum AnyHeader {
    #[cfg(feature = "v1")]
    V1(HeaderV1),
    V2(BlobHeader),
}

impl AnyHeader {
    /// The header's payload size, for the layout (before validation).
    fn payload_bytes(&self) -> Option<usize> {
        match self {
            #[cfg(feature = "v1")]
            Self::V1(h) => h.payload.element.payload_bytes(&h.network),
            Self::V2(h) => h.payload_bytes(),
        }
    }

    /// The validated version-2 header ([`HeaderV1::upgrade`] for version 1).
    fn validate(self) -> Result<BlobHeader, BlobError> {
        match self {
            #[cfg(feature = "v1")]
            Self::V1(h) => h.upgrade(),
            Self::V2(h) => {
                h.validate()?;
                Ok(h)
            }
        }
    }
}

/// Decodes the header of format `version` that starts at [`HEADER_OFFSET`] of
/// `region`, returning it and the offset (in `region`) just after it.
#[cfg_attr(not(feature = "v1"), allow(unused_variables))]
fn decode_header(region: &[u8], version: u16) -> Result<(AnyHeader, usize), BlobError> {
    let after_prefix = region
        .get(HEADER_OFFSET..)
        .ok_or(BlobError::HeaderUndecodable)?;
    #[cfg(feature = "v1")]
    if version == OLDEST_FORMAT_VERSION {
        let (header, rest) = postcard::take_from_bytes::<HeaderV1>(after_prefix)
            .map_err(|_| BlobError::HeaderUndecodable)?;
        return Ok((AnyHeader::V1(header), region.len() - rest.len()));
    }
    let (header, rest) = postcard::take_from_bytes::<BlobHeader>(after_prefix)
        .map(|(h, r)| (AnyHeader::V2(h), r))
        .map_err(|_| BlobError::HeaderUndecodable)?;
    Ok((header, region.len() - rest.len()))
}

/// Explains a checksum failure: a readable header that declares another length points
/// at truncation or trailing bytes rather than at corruption.
fn diagnose_checksum(bytes: &[u8], version: u16, stored: u32, computed: u32) -> BlobError {
    let mismatch = BlobError::ChecksumMismatch { stored, computed };
    let Ok((header, header_end)) = decode_header(bytes, version) else {
        return mismatch;
    };
    let Some(layout) = Layout::new(header_end, header.payload_bytes()) else {
        return mismatch;
    };
    let found = bytes.len();
    if layout.total > found {
        return BlobError::Truncated {
            needed: layout.total,
            found,
        };
    }
    if layout.total < found {
        // Trailing bytes only if the declared prefix is itself a valid checksummed blob.
        let body_end = layout.total - CHECKSUM_LEN;
        if let (Some(body), Some(crc)) = (bytes.get(..body_end), bytes.get(body_end..)) {
            if read_u32_le(crc) == Some(crc32(body)) {
                return BlobError::TrailingBytes {
                    expected: layout.total,
                    found,
                };
            }
        }
    }
    mismatch
}

impl<'a> Blob<'a> {
    /// Decodes and validates a blob; see the [module documentation](crate::blob) for the
    /// checks and their order. Works at any address (only [`Blob::weights`] needs
    /// alignment). Never panics and never allocates.
    ///
    /// ```
    /// use controller_core::blob::{encode, AlignedBytes, Blob, BlobError, BlobHeader, GradientMode, Provenance};
    /// use controller_core::{Bicycles, FixedPointSettings, NetworkShape, ProblemModel};
    ///
    /// let shape = NetworkShape { input_dim: 5, width: 2, depth: 1, rank: 1 };
    /// let provenance = Provenance { seed: 1, epochs: 2, mode: GradientMode::Jfb, final_loss: 0.5 };
    /// let header = BlobHeader::new(
    ///     ProblemModel::Bicycles(Bicycles::new(1)), shape, FixedPointSettings::bicycles(), provenance,
    /// )?;
    /// let weights: Vec<f32> = (0..25).map(|i| i as f32 / 16.0 - 0.75).collect();
    /// let bytes = AlignedBytes::from(encode(&header, &weights)?);
    ///
    /// let blob = Blob::decode(&bytes)?;
    /// assert_eq!(blob.header(), &header);
    /// assert_eq!(blob.weights()?, &weights[..]); // in place: points into `bytes`
    ///
    /// // Any corruption is an error, never a panic.
    /// let mut bad = bytes.to_vec();
    /// bad[100] ^= 1;
    /// assert!(matches!(Blob::decode(&bad), Err(BlobError::ChecksumMismatch { .. })));
    /// assert!(matches!(Blob::decode(&bytes[..400]), Err(BlobError::Truncated { .. })));
    /// # Ok::<(), BlobError>(())
    /// ```
    pub fn decode(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let found = bytes.len();
        let truncated = BlobError::Truncated {
            needed: MIN_BLOB_LEN,
            found,
        };
        // 1. Fixed parts.
        let magic: [u8; 4] = bytes
            .get(..4)
            .and_then(|m| m.try_into().ok())
            .ok_or(truncated)?;
        if magic != MAGIC {
            return Err(BlobError::BadMagic { found: magic });
        }
        let version = bytes
            .get(4..HEADER_OFFSET)
            .and_then(|v| v.try_into().ok())
            .map(u16::from_le_bytes)
            .ok_or(truncated)?;
        if !(OLDEST_READ_VERSION..=FORMAT_VERSION).contains(&version) {
            return Err(BlobError::UnsupportedVersion { found: version });
        }
        if found < MIN_BLOB_LEN {
            return Err(truncated);
        }
        // 2. Checksum.
        let (body, crc) = bytes
            .split_at_checked(found - CHECKSUM_LEN)
            .ok_or(truncated)?;
        let stored = read_u32_le(crc).ok_or(truncated)?;
        let computed = crc32(body);
        if stored != computed {
            return Err(diagnose_checksum(bytes, version, stored, computed));
        }
        // 3. Header: decoding, the zero padding after it, then its fields.
        let (header, header_end) = decode_header(body, version)?;
        let pad_end = header_end
            .div_ceil(PAYLOAD_ALIGN)
            .saturating_mul(PAYLOAD_ALIGN)
            .min(body.len());
        let padding = body.get(header_end..pad_end).unwrap_or(&[]);
        if padding.iter().any(|&b| b != 0) {
            return Err(BlobError::InvalidPadding);
        }
        let header = header.validate()?;
        // 4. Exact length (a layout that overflows usize needs more bytes than exist).
        let layout =
            Layout::new(header_end, header.payload_bytes()).ok_or(BlobError::Truncated {
                needed: usize::MAX,
                found,
            })?;
        if layout.total > found {
            return Err(BlobError::Truncated {
                needed: layout.total,
                found,
            });
        }
        if layout.total < found {
            return Err(BlobError::TrailingBytes {
                expected: layout.total,
                found,
            });
        }
        let payload = body.get(layout.payload_offset..).ok_or(truncated)?;
        // 5. Finite weights (and zero padding inside the payload).
        payload::check(header.payload.element, &header.network, payload)?;
        Ok(Self {
            header,
            payload,
            payload_offset: layout.payload_offset,
            version,
        })
    }

    /// The blob's problem as the type `P` (read from the record in f64, then checked
    /// against the header's n, m and bounds): a blob of another problem is refused
    /// ([`BlobError::ProblemMismatch`], or [`BlobError::UnknownProblem`] for
    /// [`ProblemModel`](crate::ProblemModel)), and so is a constant outside its domain
    /// ([`BlobError::Constant`]). [`decode`](Self::decode) followed by this is what a
    /// tool that loads blobs of known problems accepts.
    pub fn problem<P: FromRecord<f64>>(&self) -> Result<P, BlobError> {
        self.header.read_problem()
    }

    /// The format version the blob was written in (1 or 2; a version-1 header is
    /// upgraded on decoding, so [`header`](Self::header) is the same either way).
    pub fn version(&self) -> u16 {
        self.version
    }

    /// The validated header.
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }

    /// The header, consuming the blob.
    pub fn into_header(self) -> BlobHeader {
        self.header
    }

    /// The payload bytes ([`BlobHeader::payload_bytes`] of them, in the header's
    /// element type).
    pub fn payload_bytes(&self) -> &'a [u8] {
        self.payload
    }

    /// Offset of the payload from the start of the blob (a multiple of 4).
    pub fn payload_offset(&self) -> usize {
        self.payload_offset
    }

    /// The payload's element type.
    pub fn element(&self) -> ElementType {
        self.header.payload.element
    }

    fn expect_element(&self, expected: ElementType) -> Result<(), BlobError> {
        let found = self.element();
        if found == expected {
            Ok(())
        } else {
            Err(BlobError::ElementMismatch { expected, found })
        }
    }

    fn misaligned(&self) -> BlobError {
        BlobError::Misaligned {
            address: self.payload.as_ptr() as usize,
        }
    }

    /// The f32 weights in place, without copying: the payload reinterpreted as `&[f32]`.
    ///
    /// Errors: [`BlobError::ElementMismatch`] for a payload that is not
    /// [`ElementType::F32Le`], [`BlobError::Misaligned`] if the blob does not start at a
    /// 4-byte aligned address.
    pub fn weights(&self) -> Result<&'a [f32], BlobError> {
        self.expect_element(ElementType::F32Le)?;
        bytemuck::try_cast_slice::<u8, f32>(self.payload).map_err(|_| self.misaligned())
    }

    /// The binary16 weights in place ([`ElementType::F16Le`]; errors as for
    /// [`weights`](Self::weights)).
    pub fn weights_f16(&self) -> Result<&'a [f16], BlobError> {
        self.expect_element(ElementType::F16Le)?;
        let len = 2 * self.header.payload.len as usize;
        let bytes = self.payload.get(..len).ok_or(BlobError::PayloadLength {
            expected: len,
            found: self.payload.len(),
        })?;
        bytemuck::try_cast_slice::<u8, f16>(bytes).map_err(|_| self.misaligned())
    }

    /// The row-scaled int8 weights in place ([`ElementType::I8RowScaled`]; errors as
    /// for [`weights`](Self::weights)).
    pub fn weights_i8(&self) -> Result<RowScaledI8<'a>, BlobError> {
        self.expect_element(ElementType::I8RowScaled)?;
        RowScaledI8::new(self.payload).ok_or_else(|| self.misaligned())
    }

    /// The weights as f32, one by one, in parameter order, for any element type and at
    /// any alignment (f16 converted exactly, int8 dequantized as s_i · q_ij).
    pub fn weight_iter(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        let (element, shape, payload) = (self.element(), self.header.network, self.payload);
        // The payload was checked against the header, so every index is in range.
        (0..self.header.payload.len as usize)
            .map(move |i| payload::weight_at(element, &shape, payload, i).unwrap_or(f32::NAN))
    }
}

/// A parameter storage that can borrow a decoded blob's payload in place: `&[f32]`,
/// `&[f16]` or [`RowScaledI8`], one per [`ElementType`]. What
/// [`Controller::from_blob`](crate::controller::Controller::from_blob) uses to read the
/// weights of the element type it was compiled for.
pub trait BlobStorage<'a>: Encoding<f32> + Sized {
    /// The element type this storage reads.
    const ELEMENT: ElementType;
    /// Borrows the payload ([`BlobError::ElementMismatch`] for another element type,
    /// [`BlobError::Misaligned`] for a blob not 4-byte aligned).
    fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError>;
}

impl<'a> BlobStorage<'a> for &'a [f32] {
    const ELEMENT: ElementType = ElementType::F32Le;
    fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError> {
        blob.weights()
    }
}

impl<'a> BlobStorage<'a> for &'a [f16] {
    const ELEMENT: ElementType = ElementType::F16Le;
    fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError> {
        blob.weights_f16()
    }
}

impl<'a> BlobStorage<'a> for RowScaledI8<'a> {
    const ELEMENT: ElementType = ElementType::I8RowScaled;
    fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError> {
        blob.weights_i8()
    }
}

/// A byte array aligned to 4 bytes, for blobs compiled into firmware (see
/// [`include_blob!`](crate::include_blob)).
#[repr(C, align(4))]
#[derive(Clone, Copy, Debug)]
pub struct AlignedBlob<const N: usize>(pub [u8; N]);

// The alignment the payload reads rely on, for every length (checked at compile time).
const _: () = assert!(core::mem::align_of::<AlignedBlob<1>>() >= PAYLOAD_ALIGN);
const _: () = assert!(core::mem::align_of::<AlignedBlob<0>>() >= PAYLOAD_ALIGN);

impl<const N: usize> AlignedBlob<N> {
    /// The bytes.
    pub const fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

/// Includes a blob file as a 4-byte aligned `&'static [u8]` (in flash on the target),
/// ready for [`Controller::from_blob`](crate::controller::Controller::from_blob).
/// The path is relative to the file that invokes the macro, as for `include_bytes!`.
///
/// ```
/// use controller_core::{Controller, Quadrotor};
///
/// static BLOB: &[u8] = controller_core::include_blob!(concat!(
///     env!("CARGO_MANIFEST_DIR"),
///     "/../tests/fixtures/quadrotor_w8.blob"
/// ));
/// assert_eq!(BLOB.as_ptr() as usize % 4, 0);
/// let controller = Controller::<f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>::from_blob(BLOB)?;
/// # Ok::<(), controller_core::blob::BlobError>(())
/// ```
#[macro_export]
macro_rules! include_blob {
    ($path:expr) => {{
        const LEN: usize = ::core::include_bytes!($path).len();
        static ALIGNED: $crate::blob::AlignedBlob<LEN> =
            $crate::blob::AlignedBlob(*::core::include_bytes!($path));
        // Checked at compile time on the static itself, whatever its type: the payload
        // reads need the blob's start aligned to PAYLOAD_ALIGN.
        const _: () = ::core::assert!(
            ::core::mem::align_of_val(&ALIGNED) >= $crate::blob::PAYLOAD_ALIGN,
            "include_blob!: the blob's storage is not aligned to PAYLOAD_ALIGN"
        );
        ALIGNED.as_bytes()
    }};
}
