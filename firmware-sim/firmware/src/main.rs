//! Processor-in-the-loop image: the exported controller, closed-loop against the plant
//! model, on a Cortex-M4F (QEMU's mps2-an386).
//!
//! The blob is embedded at build time (see `build.rs`); the controller is
//! controller-core's [`Controller`](controller_core::Controller) in f32 reading its
//! weights in place from flash; the plant is the same problem model in f64 (soft-float
//! on this core, outside the measured region), stepped with the training rule
//! `z ← z + h f(t, z, u)`.
//!
//! Output (semihosting, one record per line, parsed by `firmware-sim pil`):
//!
//! ```text
//! JFB-PIL 1
//! SELFCHECK ok
//! PROBLEM <name> <n> <m> <steps>
//! LOAD <instructions>
//! STACK <bytes>   (stack used by the control calls, beyond the caller's frames)
//! STEP <k> <instructions> <iterations> <termination> <residual> <z_0 … z_{n−1}> <u_0 … u_{m−1}>
//! FINAL <z_0 … z_{n−1}>
//! COST <J>
//! REFERENCE <tol> <max_iter>
//! REF <k> … (as STEP, with the solver converged to `tol`)
//! REFFINAL <z_0 … z_{n−1}>
//! REFCOST <J>
//! STACKTOTAL <bytes>
//! END
//! ```
//!
//! Instruction counts come from SysTick under `qemu -icount shift=0`, where the core
//! retires one instruction per virtual nanosecond and SysTick (25 MHz) ticks every 40:
//! `instructions = ticks × 40`, with a resolution of 40 instructions.
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use controller_core::controller::WarmStart;
use controller_core::fixed_point::{FixedPointSettings, Termination};
use controller_core::Problem;
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprint, hprintln};
use panic_semihosting as _;

mod shape {
    include!(concat!(env!("OUT_DIR"), "/shape.rs"));
}
use shape::{Ctrl, INITIAL_STATE, M, N, STEPS};

static BLOB: &[u8] = controller_core::include_blob!(concat!(env!("OUT_DIR"), "/controller.blob"));

/// Instructions per SysTick tick under `-icount shift=0` on mps2-an386.
const INSTRUCTIONS_PER_TICK: u32 = 40;
/// Solver tolerance of the reference pass (f32 precision).
const REFERENCE_TOL: f32 = 1e-6;
/// Iteration cap of the reference pass.
const REFERENCE_MAX_ITER: u32 = 5_000;
/// Fill pattern of the unused stack.
const PAINT: u32 = 0x5AFE_C0DE;

extern "C" {
    static mut __sheap: u32;
    static _stack_start: u32;
}

/// Instructions elapsed since `start` (SysTick counts down, 24 bits).
fn elapsed(start: u32) -> u32 {
    let now = SYST::get_current();
    (start.wrapping_sub(now) & 0x00FF_FFFF) * INSTRUCTIONS_PER_TICK
}

/// Fills the free stack (between the end of static RAM and a margin below the
/// current stack pointer) with [`PAINT`].
fn paint_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    // SAFETY: the range lies between the end of .bss/.uninit (`__sheap`, no heap is
    // used) and 256 bytes below the live stack pointer, so it holds no live data; the
    // writes are word-aligned and volatile.
    unsafe {
        let mut p = addr_of_mut!(__sheap);
        let end = (sp - 256) as *mut u32;
        while p < end {
            p.write_volatile(PAINT);
            p = p.add(1);
        }
    }
}

/// Bytes of stack ever used: from the top of RAM down to the lowest overwritten word.
fn stack_high_water() -> usize {
    // SAFETY: reads the painted region word by word; see `paint_stack`.
    unsafe {
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let mut p = addr_of_mut!(__sheap) as *const u32;
        while (p as usize) < top && p.read_volatile() == PAINT {
            p = p.add(1);
        }
        top - p as usize
    }
}

fn print_row(values: &[f64]) {
    for v in values {
        hprint!(" {:e}", v);
    }
}

#[entry]
fn main() -> ! {
    paint_stack();
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail("peripherals already taken")
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    // The Cortex-M4F assembly kernels against the portable ones, bit for bit, on every
    // code path (about 0.27 M instructions, once).
    if controller_core::value_net::check_f32_kernels().is_err() {
        fail("the f32 kernel self-check failed");
    }
    // Paint again: the stack high-water mark is the controller's, not the self-check's.
    paint_stack();
    let t0 = SYST::get_current();
    let controller = match Ctrl::from_blob(BLOB) {
        Ok(c) => c,
        Err(_) => fail("the embedded blob does not match the compiled controller"),
    };
    let load = elapsed(t0);
    let plant = controller.header().problem;
    hprintln!("JFB-PIL 1");
    hprintln!("SELFCHECK ok");
    hprintln!("PROBLEM {} {} {} {}", plant.name(), N, M, STEPS);
    hprintln!("LOAD {}", load);

    // The controller's own stack: one cold and one warm control call on a freshly
    // painted stack, before any formatting code (core::fmt's float printing needs
    // kilobytes of stack of its own) has run.
    paint_stack();
    let control_stack = {
        let mut z32 = [0.0f32; N];
        for (a, b) in z32.iter_mut().zip(&INITIAL_STATE) {
            *a = *b as f32;
        }
        let mut warm = WarmStart::<f32, M>::new();
        // What the caller's frames already use (measured at the call site) is not the
        // controller's.
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let in_use = top - cortex_m::register::msp::read() as usize;
        let _ = controller.control(0.0, core::hint::black_box(&z32), &mut warm);
        let _ = controller.control(0.0, core::hint::black_box(&z32), &mut warm);
        stack_high_water().saturating_sub(in_use)
    };
    hprintln!("STACK {}", control_stack);
    // Pass 1, the blob's solver settings: what a deployment does, timed.
    closed_loop(&controller, "STEP", "FINAL", "COST");
    // Pass 2, the solver converged to f32 precision: comparing these states with the
    // host's tests the arithmetic, not where two slightly different roundings happened
    // to stop the iteration (with tol = 1e-3 that alone moves u by ~1e-3).
    let mut reference = controller.clone();
    let tight = FixedPointSettings {
        tol: REFERENCE_TOL,
        max_iter: REFERENCE_MAX_ITER,
        ..*controller.settings()
    };
    if reference.set_settings(tight).is_err() {
        fail("the reference settings were refused");
    }
    hprintln!("REFERENCE {:e} {}", REFERENCE_TOL, REFERENCE_MAX_ITER);
    closed_loop(&reference, "REF", "REFFINAL", "REFCOST");
    hprintln!("STACKTOTAL {}", stack_high_water());
    hprintln!("END");
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Runs the closed loop from [`INITIAL_STATE`] for [`STEPS`] steps, printing one
/// `step_tag` record per step, then `final_tag` and `cost_tag`.
fn closed_loop(controller: &Ctrl, step_tag: &str, final_tag: &str, cost_tag: &str) {
    let plant = controller.header().problem;
    let h = plant.horizon() / plant.steps() as f64;
    let mut z = INITIAL_STATE;
    let mut z32 = [0.0f32; N];
    let mut f = [0.0f64; N];
    let mut u = [0.0f64; M];
    let mut warm = WarmStart::<f32, M>::new();
    let mut cost = 0.0f64;
    for k in 0..STEPS {
        let t = k as f64 * h;
        for (a, b) in z32.iter_mut().zip(&z) {
            *a = *b as f32;
        }
        // SysTick wraps every 2^24 ticks (671 M instructions), far more than one step,
        // so the wrapping difference of two readings is exact.
        let start = SYST::get_current();
        let out = controller.control(t as f32, &z32, &mut warm);
        let instructions = elapsed(start);
        let Ok(out) = out else { fail("control failed") };
        for (a, b) in u.iter_mut().zip(&out.u) {
            *a = *b as f64;
        }
        let term = match out.termination {
            Termination::Converged => "converged",
            Termination::IterationLimit => "limit",
            Termination::NonFinite => "nonfinite",
        };
        hprint!(
            "{} {} {} {} {} {:e}",
            step_tag,
            k,
            instructions,
            out.iterations,
            term,
            out.residual as f64
        );
        print_row(&z);
        print_row(&u);
        hprintln!();
        cost += h * plant.running_cost(t, &z, &u).unwrap_or(f64::NAN);
        if plant.dynamics(t, &z, &u, &mut f).is_err() {
            fail("plant dimension mismatch");
        }
        for (zi, fi) in z.iter_mut().zip(&f) {
            *zi += h * fi;
        }
    }
    cost += plant.terminal_cost(&z).unwrap_or(f64::NAN);
    hprint!("{}", final_tag);
    print_row(&z);
    hprintln!();
    hprintln!("{} {:e}", cost_tag, cost);
}

/// Reports a fatal condition and ends the QEMU run with a failure code.
fn fail(msg: &str) -> ! {
    hprintln!("ERROR {}", msg);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    hprintln!("ERROR HardFault {:?}", ef);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
