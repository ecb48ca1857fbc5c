//! The activation σ(x) = log(eˣ + e⁻ˣ) and σ' = tanh in single precision, for
//! [`Precision::F32Act`](crate::network::Precision::F32Act).
//!
//! The same evaluation as the f64 kernels of the parent module, from one exponential
//! e = e^{−2|x|}: σ = |x| + ln(1 + e), tanh x = sign(x) (1 − e)/(1 + e), with
//! polynomials sized for f32. The argument a = pre + bias is formed in f64 and rounded
//! to f32 once; σ and tanh are computed in f32 and widened into the f64 buffers of the
//! pass, so the passes themselves do not change. Twice the lanes of the f64 kernel per
//! vector and about half the polynomial: an f32 product's operand is rounded to f32
//! anyway, so σ carries no more error into it than the product does.
//!
//! * `exp(x)`, x ∈ [−87, 0]: x = k ln 2 + r, |r| ≤ ln 2 / 2 (Cody–Waite, fdlibm's `expf`
//!   split of ln 2), e^r from its Taylor polynomial of degree 7 (truncation below
//!   6·10⁻⁹ relative), times 2^k in the exponent bits. Below −87 the result is 0
//!   (e^{−87} is near f32's smallest normal; e below it changes neither ln(1 + e) nor
//!   (1 − e)/(1 + e) in f32).
//! * `ln(1 + e)`, e ∈ [0, 1]: 1 + e = 2^k (1 + f), k ∈ {0, 1}, then the kernel of
//!   fdlibm's `__ieee754_logf` (s = f/(2 + f), a minimax polynomial of degree 4 in s²).
//! * tanh: below |x| = 1/4, where (1 − e)/(1 + e) would lose relative accuracy in f32,
//!   its Taylor series to x⁹ (the next term is below 10⁻⁸ relative there).
//!
//! Accuracy against the f64 functions, measured by the unit tests over a grid of
//! [−40, 40] and the edge values: σ within [`SIGMA_RELATIVE_ERROR`] relative and tanh
//! within [`TANH_ERROR`] absolute, the input's rounding to f32 included. As in the parent
//! module no operation is fused, so every instruction set gives the same bits.

/// Bound of |σ_f32(x) − σ(x)| / σ(x), the rounding of x to f32 included (measured
/// 1.3e-7 by the unit tests: about two f32 ulps).
pub const SIGMA_RELATIVE_ERROR: f64 = 2e-7;

/// Bound of |tanh_f32(x) − tanh(x)|, absolute (measured 9.5e-8).
pub const TANH_ERROR: f64 = 1.5e-7;

/// Below this |x| tanh is taken from its Taylor series.
const TAYLOR_BELOW: f32 = 0.25;

/// Below this argument `exp` returns 0.
const EXP_FLOOR: f32 = -87.0;

// The constants are fdlibm's (musl's `expf.c` and `logf.c`), given by their bits.
/// ln 2 in two parts (`expf`): the high part has 9 trailing zero bits, so k·LN2_HI is
/// exact for the |k| ≤ 126 used here.
const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);

/// ln 2 in two parts (`logf`).
const LOG_LN2_HI: f32 = f32::from_bits(0x3f31_7180);
const LOG_LN2_LO: f32 = f32::from_bits(0x3717_f7d1);

/// 1.5·2²³: adding it rounds a |y| < 2²² to an integer, held in the low mantissa bits.
const ROUNDER: f32 = 12_582_912.0;

/// e^x for x ≤ 0 (x in [−87, 0] evaluated, below that 0; NaN gives NaN).
#[inline(always)]
fn exp_nonpositive(x: f32) -> f32 {
    let shifted = x * std::f32::consts::LOG2_E + ROUNDER;
    let k = shifted - ROUNDER;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    // Taylor polynomial of e^r to degree 7, Horner.
    let mut p = 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^k from the integer in the low bits of `shifted`: its mantissa field is
    // 2²² + k, and shifting (2²² + k + 127) left by 23 leaves (k + 127) in the exponent
    // field (k ∈ [−126, 0] here, a normal exponent); the mask drops the rest.
    let biased = shifted.to_bits().wrapping_add(127) << 23;
    let scale = f32::from_bits(biased & 0x7f80_0000);
    let e = p * scale;
    if x < EXP_FLOOR {
        0.0
    } else {
        e
    }
}

/// fdlibm's `logf` coefficients: log(1 + f) = 2s + s·R(s²), R(z) = Lg1·z + … + Lg4·z⁴
/// (0xaaaaaa·2⁻²⁴, 0xccce13·2⁻²⁵, 0x91e9ee·2⁻²⁵, 0xf89e26·2⁻²⁶).
const LG: [f32; 4] = [
    f32::from_bits(0x3f2a_aaaa),
    f32::from_bits(0x3ecc_ce13),
    f32::from_bits(0x3e91_e9ee),
    f32::from_bits(0x3e78_9e26),
];

/// ln(1 + e) for e ∈ [0, 1] (NaN gives NaN).
#[inline(always)]
fn ln_1p_unit(e: f32) -> f32 {
    let big = e > std::f32::consts::SQRT_2 - 1.0;
    let f = if big { (e - 1.0) * 0.5 } else { e };
    let k = if big { 1.0 } else { 0.0 };
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG[1] + w * LG[3]);
    let t2 = z * (LG[0] + w * LG[2]);
    let r = t2 + t1;
    let hfsq = 0.5 * f * f;
    k * LOG_LN2_HI - ((hfsq - (s * (hfsq + r) + k * LOG_LN2_LO)) - f)
}

/// tanh x from y = |x| and e = e^{−2y}.
#[inline(always)]
fn tanh_from_exp(x: f32, y: f32, e: f32) -> f32 {
    let y2 = y * y;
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

/// (σ(x), tanh x) in f32. NaN gives NaN.
#[inline(always)]
pub fn log_cosh_and_tanh(x: f32) -> (f32, f32) {
    let y = x.abs();
    let e = exp_nonpositive(-2.0 * y);
    (y + ln_1p_unit(e), tanh_from_exp(x, y, e))
}

/// tanh x alone, in f32.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let y = x.abs();
    tanh_from_exp(x, y, exp_nonpositive(-2.0 * y))
}

/// Lanes of one f32 vector of the widest instruction set the kernels are compiled for
/// (AVX2: 8): the loops below work on blocks of this many units, so that the f32
/// arithmetic is vectorised at its own width and not at the f64 buffers' (4).
const LANES: usize = 8;

/// `f` on one block of `LANES` units: a = pre + bias rounded to f32, then `f(a)` for
/// each lane, kept in arrays so that every step is one f32 vector operation.
#[inline(always)]
fn lanes<const K: usize>(
    pre: &[f64],
    bias: &[f64],
    f: impl Fn(f32) -> [f32; K],
) -> [[f32; LANES]; K] {
    let mut a = [0.0f32; LANES];
    for ((x, &p), &b) in a.iter_mut().zip(pre).zip(bias) {
        *x = (p + b) as f32;
    }
    let mut out = [[0.0f32; LANES]; K];
    for (i, &x) in a.iter().enumerate() {
        for (o, v) in out.iter_mut().zip(f(x)) {
            if let Some(slot) = o.get_mut(i) {
                *slot = v;
            }
        }
    }
    out
}

/// The loop of [`activate`], for the instruction set it is compiled with.
#[inline(always)]
fn activate_body(pre: &mut [f64], bias: &[f64], tanh_out: &mut [f64]) {
    if bias.is_empty() {
        return;
    }
    let both = |x: f32| {
        let (s, t) = log_cosh_and_tanh(x);
        [s, t]
    };
    for (pc, tc) in pre
        .chunks_exact_mut(bias.len())
        .zip(tanh_out.chunks_exact_mut(bias.len()))
    {
        let blocks = bias.len() / LANES * LANES;
        let (p_main, p_rest) = pc.split_at_mut(blocks);
        let (t_main, t_rest) = tc.split_at_mut(blocks);
        let (b_main, b_rest) = bias.split_at(blocks);
        for ((p8, t8), b8) in p_main
            .chunks_exact_mut(LANES)
            .zip(t_main.chunks_exact_mut(LANES))
            .zip(b_main.chunks_exact(LANES))
        {
            let [s, t] = lanes(p8, b8, both);
            for ((p, t_slot), (&sv, &tv)) in p8.iter_mut().zip(t8.iter_mut()).zip(s.iter().zip(&t))
            {
                (*p, *t_slot) = (f64::from(sv), f64::from(tv));
            }
        }
        for ((p, t), &b) in p_rest.iter_mut().zip(t_rest).zip(b_rest) {
            let (s, th) = log_cosh_and_tanh((*p + b) as f32);
            (*p, *t) = (f64::from(s), f64::from(th));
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
        let blocks = bias.len() / LANES * LANES;
        let (p_main, p_rest) = pc.split_at(blocks);
        let (t_main, t_rest) = tc.split_at_mut(blocks);
        let (b_main, b_rest) = bias.split_at(blocks);
        for ((p8, t8), b8) in p_main
            .chunks_exact(LANES)
            .zip(t_main.chunks_exact_mut(LANES))
            .zip(b_main.chunks_exact(LANES))
        {
            let [t] = lanes(p8, b8, |x| [tanh(x)]);
            for (slot, &tv) in t8.iter_mut().zip(&t) {
                *slot = f64::from(tv);
            }
        }
        for ((&p, t), &b) in p_rest.iter().zip(t_rest).zip(b_rest) {
            *t = f64::from(tanh((p + b) as f32));
        }
    }
}

dispatched! {
    /// [`super::activate`] in f32: with a = pre + bias rounded to f32, `pre ← σ(a)` and
    /// `tanh ← tanh(a)`, each widened to f64.
    pub fn activate(pre: &mut [f64], bias: &[f64], tanh: &mut [f64]) => activate_body, arms activate_on
}

dispatched! {
    /// [`super::activate_tanh`] in f32.
    pub fn activate_tanh(pre: &[f64], bias: &[f64], tanh: &mut [f64]) => activate_tanh_body, arms activate_tanh_on
}

#[cfg(test)]
mod tests {
    use super::super::{log_cosh_and_tanh as double, runnable_isas};
    use super::*;

    /// A grid of [−40, 40] dense near 0, where tanh's two branches meet.
    fn grid() -> Vec<f64> {
        let mut xs: Vec<f64> = (-40_000..=40_000).map(|i| i as f64 * 1e-3).collect();
        xs.extend((-2000..=2000).map(|i| i as f64 * 2e-4));
        xs.extend([
            0.25,
            -0.25,
            0.249_999_99,
            0.250_000_01,
            43.6,
            44.0,
            1e-30,
            -1e-30,
        ]);
        xs
    }

    #[test]
    fn agrees_with_the_f64_kernel_to_the_quoted_bounds() {
        let (mut worst_sigma, mut worst_tanh) = (0.0_f64, 0.0_f64);
        for x in grid() {
            let (s64, t64) = double(x);
            let (s32, t32) = log_cosh_and_tanh(x as f32);
            worst_sigma = worst_sigma.max((f64::from(s32) - s64).abs() / s64);
            worst_tanh = worst_tanh.max((f64::from(t32) - t64).abs());
            assert_eq!(
                f64::from(tanh(x as f32)),
                f64::from(t32),
                "tanh alone at {x}"
            );
        }
        assert!(worst_sigma <= SIGMA_RELATIVE_ERROR, "σ: {worst_sigma:e}");
        assert!(worst_tanh <= TANH_ERROR, "tanh: {worst_tanh:e}");
        // Not vacuous: these are f32 errors, far above f64 rounding.
        assert!(
            worst_sigma > 1e-9 && worst_tanh > 1e-9,
            "{worst_sigma:e} {worst_tanh:e}"
        );
    }

    #[test]
    fn edges_give_the_limits_and_nan_stays_nan() {
        for x in [f64::INFINITY, 1e300, 1e30, 100.0] {
            let (s, t) = log_cosh_and_tanh(x as f32);
            assert_eq!(t, 1.0, "{x}");
            assert_eq!(f64::from(s), (x as f32) as f64, "{x}");
            let (s, t) = log_cosh_and_tanh(-x as f32);
            assert_eq!(t, -1.0, "{x}");
            assert_eq!(f64::from(s), (x as f32) as f64, "{x}");
        }
        let (s, t) = log_cosh_and_tanh(0.0);
        assert_eq!((s, t), (std::f32::consts::LN_2, 0.0));
        let (s, t) = log_cosh_and_tanh(f32::NAN);
        assert!(s.is_nan() && t.is_nan());
    }

    #[test]
    fn every_runnable_arm_equals_the_scalar_functions_to_the_bit() {
        let xs = grid();
        let w = 7;
        let cols = xs.len() / w;
        let bias: Vec<f64> = (0..w).map(|i| 0.1 * i as f64 - 0.3).collect();
        for isa in runnable_isas() {
            let mut pre = xs[..w * cols].to_vec();
            let mut tanh_out = vec![0.0; w * cols];
            // SAFETY: `runnable_isas` lists only what this machine has.
            unsafe { activate_on(isa, &mut pre, &bias, &mut tanh_out) };
            let mut tanh_only = vec![0.0; w * cols];
            // SAFETY: as above.
            unsafe { activate_tanh_on(isa, &xs[..w * cols], &bias, &mut tanh_only) };
            for (k, &x) in xs[..w * cols].iter().enumerate() {
                let a = (x + bias[k % w]) as f32;
                let (s, t) = log_cosh_and_tanh(a);
                assert_eq!(pre[k].to_bits(), f64::from(s).to_bits(), "{isa:?} σ at {a}");
                assert_eq!(
                    tanh_out[k].to_bits(),
                    f64::from(t).to_bits(),
                    "{isa:?} tanh at {a}"
                );
                assert_eq!(tanh_only[k].to_bits(), f64::from(t).to_bits(), "{isa:?}");
            }
        }
    }
}
