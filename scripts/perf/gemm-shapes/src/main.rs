//! matrixmultiply 0.3 against faer 0.24, single-threaded, on every product shape the
//! trainer's network passes issue (W = 128, chunks of c = 25 columns and 2c in the
//! second-order pass, d = 13, 21, 81 inputs for the quadrotor and 5 and 20 bicycles,
//! rank r = 10), with the layouts the passes use (weights row-major, batches
//! column-major, weight gradients accumulated into row-major C), plus the square shapes
//! of `host-trainer bench`'s machine sweep. Best of many repetitions, in µs. In f32 too:
//! matrixmultiply's `sgemm` alone and with the f64 ↔ f32 conversions that
//! `--precision f32` adds around it (`host-trainer/src/network/precision.rs`), and faer's
//! f32 product. And the `gemm` crate (faer's kernels, the trainer's f32 kernel since
//! 2026-12-21) in f64 and f32.
//!
//! `cargo run --release` (from this directory). docs/perf/trainer.md has the figures.

use std::time::Instant;

fn best<F: FnMut()>(mut f: F, reps: usize) -> f64 {
    let mut b = f64::MAX;
    for _ in 0..reps {
        let t = Instant::now();
        f();
        b = b.min(t.elapsed().as_secs_f64());
    }
    b
}

/// A product C (m × n) ← A (m × k) B (k × n) (+ C when `accumulate`), with the strides
/// (row, column) of A, B and C.
struct Case {
    name: String,
    m: usize,
    k: usize,
    n: usize,
    a: (isize, isize),
    b: (isize, isize),
    c: (isize, isize),
    accumulate: bool,
}

/// `out ← a b` (or `+=`, by `accum`) with faer in element type `$t`, on the strides of
/// `case`.
macro_rules! faer_product {
    ($t:ty, $case:expr, $a:expr, $b:expr, $out:expr, $accum:expr) => {{
        let (m, k, n) = ($case.m, $case.k, $case.n);
        // SAFETY: every stride pattern of `cases` addresses exactly the m·k, k·n and m·n
        // elements of the three vectors, and C does not alias A or B.
        let (av, bv, cv) = unsafe {
            (
                faer::MatRef::<$t>::from_raw_parts($a.as_ptr(), m, k, $case.a.0, $case.a.1),
                faer::MatRef::<$t>::from_raw_parts($b.as_ptr(), k, n, $case.b.0, $case.b.1),
                faer::MatMut::<$t>::from_raw_parts_mut(
                    $out.as_mut_ptr(),
                    m,
                    n,
                    $case.c.0,
                    $case.c.1,
                ),
            )
        };
        faer::linalg::matmul::matmul(cv, $accum, av, bv, 1.0, faer::Par::Seq);
    }};
}

/// `out ← a b` (or `+=`, by `$accum: bool`) with the `gemm` crate, on the strides of
/// `case` (gemm takes the column stride first and computes dst ← α dst + β a b).
macro_rules! gemm_crate_product {
    ($case:expr, $a:expr, $b:expr, $out:expr, $accum:expr) => {{
        let c = &$case;
        // SAFETY: as for `faer_product!`.
        unsafe {
            gemm::gemm(
                c.m,
                c.n,
                c.k,
                $out.as_mut_ptr(),
                c.c.1,
                c.c.0,
                $accum,
                $a.as_ptr(),
                c.a.1,
                c.a.0,
                $b.as_ptr(),
                c.b.1,
                c.b.0,
                1.0,
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            )
        }
    }};
}

fn cases() -> Vec<Case> {
    let case = |name: String, m: usize, k: usize, n: usize, a, b, c, accumulate| Case {
        name,
        m,
        k,
        n,
        a,
        b,
        c,
        accumulate,
    };
    let mut v = Vec::new();
    for (d, label) in [
        (13usize, "quadrotor"),
        (21, "5 bicycles"),
        (81, "20 bicycles"),
    ] {
        let di = d as isize;
        for c in [25usize, 50] {
            v.push(case(
                format!("{label}: K0 s     128x{d}·{d}x{c}"),
                128,
                d,
                c,
                (di, 1),
                (1, di),
                (1, 128),
                false,
            ));
            v.push(case(
                format!("{label}: K0ᵀ u    {d}x128·128x{c}"),
                d,
                128,
                c,
                (1, di),
                (1, 128),
                (1, di),
                true,
            ));
            v.push(case(
                format!("{label}: K̄0 += E sᵀ 128x{c}·{c}x{d}"),
                128,
                c,
                d,
                (1, 128),
                (di, 1),
                (di, 1),
                true,
            ));
            v.push(case(
                format!("{label}: A s      10x{d}·{d}x{c}"),
                10,
                d,
                c,
                (di, 1),
                (1, di),
                (1, 10),
                false,
            ));
            v.push(case(
                format!("{label}: Aᵀ(A s)  {d}x10·10x{c}"),
                d,
                10,
                c,
                (1, di),
                (1, 10),
                (1, di),
                true,
            ));
            v.push(case(
                format!("{label}: Ā += (A v) sᵀ 10x{c}·{c}x{d}"),
                10,
                c,
                d,
                (1, 10),
                (di, 1),
                (di, 1),
                true,
            ));
        }
    }
    for c in [25usize, 50] {
        v.push(case(
            format!("K h        128x128·128x{c}"),
            128,
            128,
            c,
            (128, 1),
            (1, 128),
            (1, 128),
            false,
        ));
        v.push(case(
            format!("Kᵀ u       128x128·128x{c}"),
            128,
            128,
            c,
            (1, 128),
            (1, 128),
            (1, 128),
            true,
        ));
        v.push(case(
            format!("K̄ += E Xᵀ  128x{c}·{c}x128"),
            128,
            c,
            128,
            (1, 128),
            (128, 1),
            (128, 1),
            true,
        ));
    }
    for c in [100usize, 300] {
        v.push(case(
            format!("K h        128x128·128x{c}"),
            128,
            128,
            c,
            (128, 1),
            (1, 128),
            (1, 128),
            false,
        ));
    }
    for s in [256usize, 512] {
        let si = s as isize;
        v.push(case(
            format!("square     {s}x{s}·{s}x{s}"),
            s,
            s,
            s,
            (si, 1),
            (1, si),
            (1, si),
            false,
        ));
    }
    v
}

fn main() {
    println!(
        "| product | matrixmultiply µs | faer µs | faer / matrixmultiply | sgemm µs | sgemm + f64↔f32 copies µs | (sgemm + copies) / dgemm | faer f32 µs | faer f32 / sgemm | gemm µs | gemm / matrixmultiply | gemm f32 µs | gemm f32 / sgemm |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for c in cases() {
        let (m, k, n) = (c.m, c.k, c.n);
        let a: Vec<f64> = (0..m * k).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..k * n).map(|i| (i as f64 * 0.11).cos()).collect();
        let mut out = vec![0.0; m * n];
        let reps = (1e9 / (2.0 * (m * k * n) as f64)) as usize + 10;
        let beta = if c.accumulate { 1.0 } else { 0.0 };
        // SAFETY: every stride pattern above addresses exactly the m·k, k·n and m·n
        // elements of the three vectors, and C does not alias A or B.
        let t_mm = best(
            || unsafe {
                matrixmultiply::dgemm(
                    m,
                    k,
                    n,
                    1.0,
                    a.as_ptr(),
                    c.a.0,
                    c.a.1,
                    b.as_ptr(),
                    c.b.0,
                    c.b.1,
                    beta,
                    out.as_mut_ptr(),
                    c.c.0,
                    c.c.1,
                )
            },
            reps,
        );
        let accum = if c.accumulate {
            faer::Accum::Add
        } else {
            faer::Accum::Replace
        };
        let t_faer = best(|| faer_product!(f64, c, a, b, out, accum), reps);
        let t_g = best(|| gemm_crate_product!(c, a, b, out, c.accumulate), reps);
        // f32: the same product in single precision, alone and with what a mixed-precision
        // pass adds around it (B converted to f32, C computed in f32 and added to the f64
        // C). A is a weight matrix, converted once per gradient, so it is not counted.
        let a32: Vec<f32> = a.iter().map(|&x| x as f32).collect();
        let mut b32 = vec![0.0f32; k * n];
        let mut out32 = vec![0.0f32; m * n];
        let sgemm = |b32: &[f32], out32: &mut [f32]| unsafe {
            // SAFETY: as for dgemm, on the f32 copies.
            matrixmultiply::sgemm(
                m,
                k,
                n,
                1.0,
                a32.as_ptr(),
                c.a.0,
                c.a.1,
                b32.as_ptr(),
                c.b.0,
                c.b.1,
                0.0,
                out32.as_mut_ptr(),
                c.c.0,
                c.c.1,
            )
        };
        let t_s = best(|| sgemm(&b32, &mut out32), reps);
        let t_fs = best(
            || faer_product!(f32, c, a32, b32, out32, faer::Accum::Replace),
            reps,
        );
        let t_gs = best(|| gemm_crate_product!(c, a32, b32, out32, false), reps);
        let t_sc = best(
            || {
                for (y, &x) in b32.iter_mut().zip(&b) {
                    *y = x as f32;
                }
                sgemm(&b32, &mut out32);
                if c.accumulate {
                    for (y, &x) in out.iter_mut().zip(&out32) {
                        *y += f64::from(x);
                    }
                } else {
                    for (y, &x) in out.iter_mut().zip(&out32) {
                        *y = f64::from(x);
                    }
                }
            },
            reps,
        );
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            c.name,
            t_mm * 1e6,
            t_faer * 1e6,
            t_faer / t_mm,
            t_s * 1e6,
            t_sc * 1e6,
            t_sc / t_mm,
            t_fs * 1e6,
            t_fs / t_s,
            t_g * 1e6,
            t_g / t_mm,
            t_gs * 1e6,
            t_gs / t_s
        );
    }
}
