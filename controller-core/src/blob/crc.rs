//! The blob's checksum: CRC-32 (IEEE 802.3, as zlib), from the `crc` crate.
//!
//! CRC-32/ISO-HDLC: reflected polynomial 0xEDB88320, initial value and final XOR
//! 0xFFFFFFFF; the CRC of zlib, PNG and Python's `zlib.crc32` (which
//! `scripts/read_blob.py` uses). The `crc` crate is `no_std` and `forbid(unsafe_code)`;
//! its default implementation is the same byte-wise 256-entry table (1 KiB, built at
//! compile time) that this module used to write out by hand. Measured on the
//! Cortex-M4F (QEMU, 4×128 quadrotor blob of 206,612 bytes): the same instructions per
//! control step, 32 bytes more flash, and 12,920 more instructions (+0.7 %) for the one
//! blob load at power-on (1,931,800 against 1,918,880).

//!
//! Without the `crc-table` feature (on by default) the crate's bit-at-a-time
//! implementation is used instead: the same checksum, 1 KiB less flash, and about
//! five times the instructions for the blob load at power-on (the control step does not
//! compute it). The smallest images (`firmware-sim/lean`, the PIL image) leave it out.

/// The CRC-32 of the `crc` crate's catalogue that blobs use: byte-wise table.
#[cfg(feature = "crc-table")]
const BLOB_CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
/// The CRC-32 of the `crc` crate's catalogue that blobs use: bit at a time, no table.
#[cfg(not(feature = "crc-table"))]
const BLOB_CRC: crc::Crc<u32, crc::NoTable> =
    crc::Crc::<u32, crc::NoTable>::new(&crc::CRC_32_ISO_HDLC);

/// CRC-32 (IEEE 802.3; the one of zlib, PNG and Python's `zlib.crc32`):
/// reflected polynomial 0xEDB88320, initial value and final XOR 0xFFFFFFFF.
/// `crc32(b"123456789") == 0xCBF4_3926`.
pub fn crc32(bytes: &[u8]) -> u32 {
    BLOB_CRC.checksum(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    /// The bit-at-a-time definition (what the removed hand-written table encoded), on
    /// every length up to 64 and every byte value.
    #[test]
    fn agrees_with_the_bitwise_definition() {
        fn bitwise(bytes: &[u8]) -> u32 {
            let mut c = !0u32;
            for &b in bytes {
                c ^= u32::from(b);
                for _ in 0..8 {
                    c = if c & 1 != 0 {
                        0xEDB8_8320 ^ (c >> 1)
                    } else {
                        c >> 1
                    };
                }
            }
            !c
        }
        let data: [u8; 256] = core::array::from_fn(|i| (i as u8).wrapping_mul(167) ^ 0x5a);
        for len in 0..=64 {
            assert_eq!(crc32(&data[..len]), bitwise(&data[..len]), "length {len}");
        }
        assert_eq!(crc32(&data), bitwise(&data));
        // Both implementations, whichever the `crc-table` feature picks for `crc32`.
        let no_table = crc::Crc::<u32, crc::NoTable>::new(&crc::CRC_32_ISO_HDLC);
        let table = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);
        for len in [0, 1, 7, 64, 255, 256] {
            assert_eq!(no_table.checksum(&data[..len]), bitwise(&data[..len]));
            assert_eq!(table.checksum(&data[..len]), bitwise(&data[..len]));
        }
    }
}
