//! The stored parameter elements (f32, f64, binary16, int8) and their exact conversion
//! to the working scalar, as the kernels load them. Below both [`super::encoding`] and
//! the kernels, which use it.

use half::f16;

use crate::scalar::Real;

/// A stored parameter element: f32, f64, binary16 or int8.
pub trait Element: Copy + core::fmt::Debug {
    /// Whether the element is a finite number (every int8 is).
    fn is_finite_element(self) -> bool;
}

impl<S: Real> Element for S {
    fn is_finite_element(self) -> bool {
        self.is_finite()
    }
}

impl Element for f16 {
    fn is_finite_element(self) -> bool {
        self.is_finite()
    }
}

impl Element for i8 {
    fn is_finite_element(self) -> bool {
        true
    }
}

/// An element that the kernels convert to the working scalar `S` as they load it. The
/// identity for `S` itself.
pub trait Load<S>: Element {
    /// The element as an `S` (exact for f16 → f32, i8 → f32 and f32 → f64).
    fn load(self) -> S;
}

impl<S: Real> Load<S> for S {
    #[inline(always)]
    fn load(self) -> S {
        self
    }
}

/// The f32 row scales and vectors of int8 storage under an f64 network.
impl Load<f64> for f32 {
    #[inline(always)]
    fn load(self) -> f64 {
        f64::from(self)
    }
}

/// binary16 → binary32, exact: on a Cortex-M with an FPU one VCVTB.F32.F16 (every
/// value, subnormals included; with the reset FPSCR, IEEE half precision), which is
/// also what the f16 assembly kernels convert with, so an image carries no software
/// conversion. The self-check (`check_f16_kernels`) compares the kernels that use it
/// with `half`'s conversion.
#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
#[inline(always)]
pub(crate) fn widen_f16(h: f16) -> f32 {
    let bits: u32;
    // SAFETY: register moves and VCVTB on s15, which the block saves and restores on
    // the stack (see `scalar::sqrt_f32`); no memory of the program is touched.
    unsafe {
        core::arch::asm!(
            "vpush {{s15}}",
            "vmov s15, {h}",
            "vcvtb.f32.f16 s15, s15",
            "vmov {y}, s15",
            "vpop {{s15}}",
            h = in(reg) u32::from(h.to_bits()),
            y = lateout(reg) bits,
            options(pure, nomem, preserves_flags)
        );
    }
    f32::from_bits(bits)
}

/// binary16 → binary32, exact. Normal numbers by moving the fields (a few integer
/// instructions, where `half`'s software conversion takes about 20); zeros,
/// subnormals, infinities and NaN by `half`.
#[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
#[inline(always)]
pub(crate) fn widen_f16(h: f16) -> f32 {
    let bits = u32::from(h.to_bits());
    let exponent = bits & 0x7c00;
    if exponent != 0 && exponent != 0x7c00 {
        // Sign to bit 31; exponent and mantissa to bits 13…27, rebiased by 127 − 15.
        f32::from_bits(((bits & 0x8000) << 16) | (((bits & 0x7fff) << 13) + (112 << 23)))
    } else {
        h.to_f32()
    }
}

impl<S: Real> Load<S> for f16 {
    #[inline(always)]
    fn load(self) -> S {
        // f16 → f32 is exact, and so is f32 → f64.
        S::from_f64(f64::from(widen_f16(self)))
    }
}

impl<S: Real> Load<S> for i8 {
    #[inline(always)]
    fn load(self) -> S {
        S::from_f64(f64::from(self))
    }
}
