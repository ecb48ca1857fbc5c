//! The activation σ(x) = log(eˣ + e⁻ˣ) and σ' = tanh for the batched passes.
//!
//! The function is controller-core's ([`controller_core::value_net::log_cosh_activation`],
//! [`controller_core::value_net::log_cosh_derivative`]); this is a faster evaluation of
//! the same mathematics for the trainer's hot loops, where it runs W·nTh times per
//! column in each of the two passes. From one exponential:
//!
//! ```text
//! e = e^{−2|x|} ∈ [0, 1],   σ = |x| + ln(1 + e),   tanh x = sign(x) (1 − e)/(1 + e)
//! ```
//!
//! Below |x| = 1/64, where (1 − e)/(1 + e) loses relative accuracy, tanh comes from its
//! Taylor series to x⁹ (the next term is below 10⁻²⁰ relative there).
//!
//! # Why its own exp and log
//!
//! With the platform's libm the exponential and the logarithm were 21 % of a training
//! gradient's instructions (docs/perf/trainer.md): one scalar call each per unit and
//! pass. Both are written here as straight-line polynomials with no table and no
//! branch, so that a loop over a layer's units vectorises, and [`activate`] and
//! [`activate_tanh`] compile that loop for AVX-512 and AVX2 as well as the baseline and
//! choose at run time.
//!
//! * `exp(x)`, x ∈ [−700, 0]: x = k ln 2 + r with |r| ≤ ln 2 / 2 (Cody–Waite, ln 2 in
//!   two parts), e^r from its Taylor polynomial of degree 13 (truncation below
//!   5·10⁻¹⁸ relative), times 2^k built in the exponent bits. Below −700 the result is
//!   0: e < 10⁻³⁰⁴ changes neither ln(1 + e) nor (1 − e)/(1 + e) in f64.
//! * `ln(1 + e)`, e ∈ [0, 1]: 1 + e = 2^k (1 + f) with k ∈ {0, 1} and
//!   f ∈ [√2/2 − 1, √2 − 1], then fdlibm's `__ieee754_log` kernel (s = f/(2 + f) and
//!   its minimax polynomial in s², error below 1 ulp). This also avoids the rounding of
//!   1 + e that `(1 + e).ln()` had.
//!
//! No operation is fused (Rust does not contract a·b + c), so every target computes the
//! same bits: a run is reproducible whichever instruction set the machine has, and the
//! scalar functions below equal the batch kernels to the bit (a unit test checks it).
//! The trainer does not need bit-identity with the controller (which runs in f32
//! anyway), only agreement to rounding, which the unit test bounds.

/// Below this |x| tanh is taken from its Taylor series.
const TAYLOR_BELOW: f64 = 1.0 / 64.0;

/// Below this argument `exp` returns 0.
const EXP_FLOOR: f64 = -700.0;

// The decimal constants below are fdlibm's, digit for digit as published; they round to
// the intended doubles.
/// ln 2 in two parts: the high part has 32 trailing zero bits, so k·LN2_HI is exact for
/// |k| < 2²⁰ (fdlibm).
#[allow(clippy::excessive_precision)]
const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
#[allow(clippy::excessive_precision)]
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;

/// 1.5·2⁵²: adding it rounds a |y| < 2⁵¹ to an integer, held in the low mantissa bits.
const ROUNDER: f64 = 6_755_399_441_055_744.0;

/// e^x for x ≤ 0 (x in [−700, 0] evaluated, below that 0; NaN gives NaN).
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
    let shifted = x * std::f64::consts::LOG2_E + ROUNDER;
    let k = shifted - ROUNDER;
    // r = x − k ln 2, exactly in two parts, |r| ≤ ln 2 / 2 (+ rounding).
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor polynomial of e^r to degree 13, Horner.
    let mut p = 1.0 / 6_227_020_800.0; // 1/13!
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^k from the integer in the low bits of `shifted` (k ∈ [−1010, 0] here, so
    // k + 1023 is a normal exponent); the mask keeps the exponent field only.
    let biased = shifted.to_bits().wrapping_add(1023) << 52;
    let scale = f64::from_bits(biased & 0x7ff0_0000_0000_0000);
    let e = p * scale;
    if x < EXP_FLOOR {
        0.0
    } else {
        e
    }
}

/// fdlibm's minimax coefficients `Lg1`…`Lg7`: with s = f/(2 + f),
/// log(1 + f) = 2s + s·R(s²), R(z) = Lg1·z + Lg2·z² + … + Lg7·z⁷ (|error| < 2⁻⁵⁸·⁴⁵).
#[allow(clippy::excessive_precision)]
const LG: [f64; 7] = [
    6.666_666_666_666_735_130e-1,
    3.999_999_999_940_941_908e-1,
    2.857_142_874_366_239_149e-1,
    2.222_219_843_214_978_396e-1,
    1.818_357_216_161_805_012e-1,
    1.531_383_769_920_937_332e-1,
    1.479_819_860_511_658_591e-1,
];

/// ln(1 + e) for e ∈ [0, 1] (NaN gives NaN).
#[inline(always)]
fn ln_1p_unit(e: f64) -> f64 {
    // 1 + e = 2^k (1 + f), k ∈ {0, 1}: above √2 − 1, f = (1 + e)/2 − 1 = (e − 1)/2.
    let big = e > std::f64::consts::SQRT_2 - 1.0;
    let f = if big { (e - 1.0) * 0.5 } else { e };
    let k = if big { 1.0 } else { 0.0 };
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG[1] + w * (LG[3] + w * LG[5]));
    let t2 = z * (LG[0] + w * (LG[2] + w * (LG[4] + w * LG[6])));
    let r = t2 + t1;
    let hfsq = 0.5 * f * f;
    k * LN2_HI - ((hfsq - (s * (hfsq + r) + k * LN2_LO)) - f)
}

/// tanh x from y = |x| and e = e^{−2y}.
#[inline(always)]
fn tanh_from_exp(x: f64, y: f64, e: f64) -> f64 {
    let y2 = y * y;
    // tanh y = y − y³/3 + 2y⁵/15 − 17y⁷/315 + 62y⁹/2835 − …
    let series = y
        * (1.0
            + y2 * (-1.0 / 3.0 + y2 * (2.0 / 15.0 + y2 * (-17.0 / 315.0 + y2 * (62.0 / 2835.0)))));
    let quotient = (1.0 - e) / (1.0 + e);
    let t = if y < TAYLOR_BELOW { series } else { quotient };
    if x < 0.0 {
        -t
    } else {
        t
    }
}

/// (σ(x), tanh x). NaN gives NaN.
#[inline(always)]
pub fn log_cosh_and_tanh(x: f64) -> (f64, f64) {
    let y = x.abs();
    let e = exp_nonpositive(-2.0 * y);
    (y + ln_1p_unit(e), tanh_from_exp(x, y, e))
}

/// tanh x alone (where σ(x) is not needed: the last layer's σ enters only φ itself,
/// never ∇φ, so the gradient pass without φ and the second-order pass skip its
/// logarithm).
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let y = x.abs();
    tanh_from_exp(x, y, exp_nonpositive(-2.0 * y))
}

/// The loop of [`activate`], for the instruction set it is compiled with.
#[inline(always)]
fn activate_body(pre: &mut [f64], bias: &[f64], tanh_out: &mut [f64]) {
    if bias.is_empty() {
        return;
    }
    for (pc, tc) in pre
        .chunks_exact_mut(bias.len())
        .zip(tanh_out.chunks_exact_mut(bias.len()))
    {
        for ((p, t), &b) in pc.iter_mut().zip(tc).zip(bias) {
            (*p, *t) = log_cosh_and_tanh(*p + b);
        }
    }
}

/// The loop of [`activate_tanh`], for the instruction set it is compiled with.
#[inline(always)]
fn activate_tanh_body(pre: &[f64], bias: &[f64], tanh_out: &mut [f64]) {
    if bias.is_empty() {
        return;
    }
    for (pc, tc) in pre
        .chunks_exact(bias.len())
        .zip(tanh_out.chunks_exact_mut(bias.len()))
    {
        for ((&p, t), &b) in pc.iter().zip(tc).zip(bias) {
            *t = tanh(p + b);
        }
    }
}

/// The widest instruction set the batch kernels are compiled for that this machine has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Isa {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Baseline,
}

/// Detected at every call; `is_x86_feature_detected!` caches the CPUID result itself.
pub(super) fn isa() -> Isa {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512dq") {
            return Isa::Avx512;
        }
        if std::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
    }
    Isa::Baseline
}

/// Every [`Isa`] this machine can run, the baseline first.
#[allow(dead_code)]
pub(super) fn runnable_isas() -> Vec<Isa> {
    let mut all = vec![Isa::Baseline];
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            all.push(Isa::Avx2);
        }
        if std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("avx512dq") {
            all.push(Isa::Avx512);
        }
    }
    all
}

/// A public batch kernel that runs `$body` compiled for the widest [`Isa`] this machine
/// has. No FMA is enabled on purpose: the bits must not depend on the machine.
///
/// With `, arms $on`, the arms are those of a second function `$on(isa, …)` (unsafe: the
/// machine must have `isa`'s features, see [`runnable_isas`]), so that a test can run
/// each compiled arm by itself.
macro_rules! dispatched {
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:ident, arms $on:ident) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) {
            // SAFETY: `isa` detected the features of the arm it names.
            unsafe { $on($crate::network::activation::isa(), $($arg),*) }
        }

        #[doc = concat!("[`", stringify!($name), "`] compiled for `isa`.")]
        ///
        /// # Safety
        ///
        /// This machine must have the features of `isa` (one of [`runnable_isas`]).
        #[allow(dead_code)]
        pub(super) unsafe fn $on(isa: $crate::network::activation::Isa, $($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512dq")]
            fn avx512($($arg: $ty),*) {
                $body($($arg),*);
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2($($arg: $ty),*) {
                $body($($arg),*);
            }
            match isa {
                // SAFETY (both arms): the caller vouches for the features.
                #[cfg(target_arch = "x86_64")]
                $crate::network::activation::Isa::Avx512 => unsafe { avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                $crate::network::activation::Isa::Avx2 => unsafe { avx2($($arg),*) },
                $crate::network::activation::Isa::Baseline => $body($($arg),*),
            }
        }
    };
    ($(#[$doc:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) => $body:ident) => {
        $(#[$doc])*
        $vis fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512dq")]
            fn avx512($($arg: $ty),*) {
                $body($($arg),*);
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2($($arg: $ty),*) {
                $body($($arg),*);
            }
            match $crate::network::activation::isa() {
                // SAFETY (both arms): `isa` detected the features the function is
                // compiled with.
                #[cfg(target_arch = "x86_64")]
                $crate::network::activation::Isa::Avx512 => unsafe { avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                $crate::network::activation::Isa::Avx2 => unsafe { avx2($($arg),*) },
                $crate::network::activation::Isa::Baseline => $body($($arg),*),
            }
        }
    };
}
pub(super) use dispatched;

pub mod single;

dispatched! {
    /// A layer's activation for every column: with a = pre + bias (bias added to each
    /// column of `pre`, a W × cols column-major matrix, W = `bias.len()`), `pre ← σ(a)`
    /// and `tanh ← tanh(a)`. Columns beyond the shorter of the two slices are left alone.
    pub fn activate(pre: &mut [f64], bias: &[f64], tanh: &mut [f64]) => activate_body, arms activate_on
}

dispatched! {
    /// tanh(pre + bias) for every column into `tanh` (as [`activate`], without σ).
    pub fn activate_tanh(pre: &[f64], bias: &[f64], tanh: &mut [f64]) => activate_tanh_body, arms activate_tanh_on
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller_core::value_net::{log_cosh_activation, log_cosh_derivative};

    /// Points from −40 to 40, also scaled down to the Taylor and tiny ranges.
    fn grid() -> Vec<f64> {
        let mut xs = Vec::new();
        let mut x = -40.0;
        while x <= 40.0 {
            xs.extend([x, x * 1e-3, x * 1e-9]);
            x += 0.00137;
        }
        xs
    }

    #[test]
    fn agrees_with_core_to_rounding() {
        let mut worst_sigma: f64 = 0.0;
        let mut worst_tanh_abs: f64 = 0.0;
        let mut worst_tanh_rel: f64 = 0.0;
        for xx in grid() {
            let (s, t) = log_cosh_and_tanh(xx);
            let (cs, ct) = (log_cosh_activation(xx), log_cosh_derivative(xx));
            worst_sigma = worst_sigma.max((s - cs).abs() / cs);
            worst_tanh_abs = worst_tanh_abs.max((t - ct).abs());
            assert_eq!(t.to_bits(), tanh(xx).to_bits());
            if ct != 0.0 {
                worst_tanh_rel = worst_tanh_rel.max((t - ct).abs() / ct.abs());
            }
        }
        println!(
            "σ rel {worst_sigma:.1e}, tanh abs {worst_tanh_abs:.1e}, rel {worst_tanh_rel:.1e}"
        );
        assert!(worst_sigma <= 4e-16);
        assert!(worst_tanh_abs <= 4e-16);
        assert!(worst_tanh_rel <= 2e-14);
        assert!(log_cosh_and_tanh(f64::NAN).0.is_nan() && log_cosh_and_tanh(f64::NAN).1.is_nan());
        assert_eq!(log_cosh_and_tanh(0.0), (std::f64::consts::LN_2, 0.0));
        assert_eq!(log_cosh_and_tanh(1e300).1, 1.0);
        assert_eq!(log_cosh_and_tanh(-1e300), (1e300, -1.0));
        assert_eq!(log_cosh_and_tanh(f64::INFINITY), (f64::INFINITY, 1.0));
    }

    #[test]
    fn exp_and_log_kernels_are_accurate_on_their_ranges() {
        // Against std's exp and ln_1p (correctly rounded to within 1 ulp on glibc).
        let mut worst_exp: f64 = 0.0;
        let mut worst_log: f64 = 0.0;
        for i in 0..=200_000 {
            let x = -700.0 * (i as f64 / 200_000.0).powi(3);
            worst_exp = worst_exp.max((exp_nonpositive(x) / x.exp() - 1.0).abs());
            let e = i as f64 / 200_000.0;
            if e > 0.0 {
                worst_log = worst_log.max((ln_1p_unit(e) / e.ln_1p() - 1.0).abs());
            }
        }
        println!("exp rel {worst_exp:.2e}, ln(1+e) rel {worst_log:.2e}");
        assert!(worst_exp <= 5e-16, "exp: {worst_exp:e}");
        assert!(worst_log <= 3e-16, "ln(1 + e): {worst_log:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-701.0), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
        assert!(exp_nonpositive(f64::NAN).is_nan());
        assert_eq!(ln_1p_unit(0.0), 0.0);
        assert!((ln_1p_unit(1.0) - std::f64::consts::LN_2).abs() <= f64::EPSILON * 0.5);
    }

    #[test]
    fn batch_kernels_equal_the_scalar_functions_to_the_bit() {
        // Whatever instruction set `activate` picks here, it must give the scalar bits.
        let xs = grid();
        let w = 7; // odd, so that the vector loops have a remainder
        let cols = xs.len() / w;
        let bias: Vec<f64> = (0..w).map(|j| 0.1 * j as f64 - 0.3).collect();
        let mut pre = xs[..w * cols].to_vec();
        pre.push(f64::NAN); // beyond the last full column: left alone
        let mut t = vec![0.0; w * cols];
        let mut t_only = vec![0.0; w * cols];
        activate_tanh(&pre, &bias, &mut t_only);
        activate(&mut pre, &bias, &mut t);
        for (i, &x) in xs[..w * cols].iter().enumerate() {
            let (s, tt) = log_cosh_and_tanh(x + bias[i % w]);
            assert_eq!(pre[i].to_bits(), s.to_bits(), "σ at {i}");
            assert_eq!(t[i].to_bits(), tt.to_bits(), "tanh at {i}");
            assert_eq!(t_only[i].to_bits(), tt.to_bits(), "tanh only at {i}");
        }
        assert!(pre[w * cols].is_nan());
        // The baseline loop (what a machine without AVX2 runs) gives the same bits.
        let mut pre_base = xs[..w * cols].to_vec();
        let mut t_base = vec![0.0; w * cols];
        activate_body(&mut pre_base, &bias, &mut t_base);
        assert!(pre_base
            .iter()
            .zip(&pre)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        assert!(t_base
            .iter()
            .zip(&t)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    /// Edge values: zeros, subnormals, the tiny and Taylor ranges' borders, large
    /// arguments where tanh saturates and σ(x) = |x| − ln 2, the largest finite values,
    /// infinities and NaN.
    fn edge_values() -> Vec<f64> {
        let mut xs = vec![
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            f64::from_bits(1),
            -f64::from_bits(1),
            f64::EPSILON,
            1e-300,
            1e-160,
            1e-8,
            1.0,
            18.0,
            19.0625,
            22.0,
            354.0,
            355.0,
            709.0,
            710.0,
            1e300,
            f64::MAX,
            f64::INFINITY,
            f64::NAN,
        ];
        // Around every power of two from 2⁻³⁰ to 2¹⁰, both signs, with its neighbours.
        for e in -30..=10 {
            let x = 2f64.powi(e);
            xs.extend([
                x,
                f64::from_bits(x.to_bits() - 1),
                f64::from_bits(x.to_bits() + 1),
            ]);
        }
        let negated: Vec<f64> = xs.iter().map(|x| -x).collect();
        xs.extend(negated);
        xs
    }

    /// Each arm of `activate` and `activate_tanh` compiled here that this machine can run
    /// (baseline, AVX2, AVX-512), called directly, gives the bits of the scalar
    /// functions on the grid and the edge values, with a zero bias (so the arguments
    /// are exactly the edge values) and a nonzero one.
    #[test]
    fn every_runnable_arm_equals_the_scalar_functions_to_the_bit() {
        let mut xs = edge_values();
        xs.extend(grid().into_iter().step_by(7));
        let w = 5; // odd, so that the vector loops have a remainder
        xs.truncate(xs.len() / w * w);
        let arms = runnable_isas();
        eprintln!("arms run on this machine: {arms:?}");
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            assert!(arms.contains(&Isa::Avx2));
        }
        for bias in [vec![0.0; w], vec![0.25, -0.5, 1e-9, -3.0, 20.0]] {
            for &arm in &arms {
                let mut sigma = xs.clone();
                let mut t = vec![f64::NAN; xs.len()];
                let mut t_only = vec![f64::NAN; xs.len()];
                // SAFETY: `runnable_isas` lists only what this machine has.
                unsafe {
                    activate_tanh_on(arm, &xs, &bias, &mut t_only);
                    activate_on(arm, &mut sigma, &bias, &mut t);
                }
                for (i, &x) in xs.iter().enumerate() {
                    let a = x + bias[i % w];
                    let (s, tt) = log_cosh_and_tanh(a);
                    assert_eq!(sigma[i].to_bits(), s.to_bits(), "{arm:?} σ({a:e})");
                    assert_eq!(t[i].to_bits(), tt.to_bits(), "{arm:?} tanh({a:e})");
                    assert_eq!(
                        t_only[i].to_bits(),
                        tt.to_bits(),
                        "{arm:?} tanh only ({a:e})"
                    );
                }
            }
        }
    }
}
