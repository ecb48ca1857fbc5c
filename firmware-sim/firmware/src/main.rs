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
//! ELEMENT <f32|f16|int8>   (the blob's weight element type)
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
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprint, hprintln};
use panic_semihosting as _;

mod closed_loop;
mod shape {
    include!(concat!(env!("OUT_DIR"), "/shape.rs"));
}
use shape::{Ctrl, ELEMENT, INITIAL_STATE, M, METHOD, N, STEPS};

static BLOB: &[u8] = controller_core::include_blob!(concat!(env!("OUT_DIR"), "/controller.blob"));

/// Instructions per SysTick tick under `-icount shift=0` on mps2-an386.
const INSTRUCTIONS_PER_TICK: u32 = 40;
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

/// SysTick as an instruction clock (see the module docs).
struct SysTickClock;

impl closed_loop::Clock for SysTickClock {
    fn start(&self) -> u32 {
        SYST::get_current()
    }
    fn instructions_since(&self, start: u32) -> u32 {
        elapsed(start)
    }
}

/// Semihosting standard output as a `core::fmt::Write`.
struct Semihosting;

impl core::fmt::Write for Semihosting {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        hprint!("{}", s);
        Ok(())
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

    // The Cortex-M4F assembly kernels and the portable ones against a plain-loop
    // reference, bit for bit, on every code path (once, before the figures are taken).
    if controller_core::value_net::check_f32_kernels().is_err() {
        fail("the f32 kernel self-check failed");
    }
    if controller_core::value_net::check_f16_kernels().is_err() {
        fail("the f16 kernel self-check failed");
    }
    if controller_core::value_net::check_i8_kernels().is_err() {
        fail("the int8 kernel self-check failed");
    }
    // Paint again: the stack high-water mark is the controller's, not the self-check's.
    paint_stack();
    let t0 = SYST::get_current();
    let controller = match Ctrl::from_blob(BLOB) {
        Ok(mut c) => {
            c.set_method(METHOD);
            c
        }
        Err(_) => fail("the embedded blob does not match the compiled controller"),
    };
    let load = elapsed(t0);
    let problem = &controller.header().problem;
    hprintln!("JFB-PIL 1");
    hprintln!("SELFCHECK ok");
    hprintln!("PROBLEM {} {} {} {}", problem.name, N, M, STEPS);
    hprintln!("ELEMENT {}", ELEMENT);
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
    // The deployed pass (timed), then the reference pass the host compares with.
    if let Err(msg) = closed_loop::both_passes(&controller, &SysTickClock, &mut Semihosting) {
        fail(msg);
    }
    hprintln!("STACKTOTAL {}", stack_high_water());
    hprintln!("END");
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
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
