//! Minimal deployment image: one controller for the embedded blob, nothing else that a
//! deployment would not carry, built for size (see `Cargo.toml`). `firmware-sim pil`
//! builds it beside the PIL image and reports its flash, static RAM, stack and
//! instructions per control step.
//!
//! The closed loop is the controller's own problem model in f32 (the scaffolding a
//! real deployment replaces by its sensors and actuators; it shares the controller's
//! code, so it adds little flash), stepped with `z ← z + h f(t, z, u)` from the same
//! initial state as the PIL image. The control call does no formatting; the report is
//! written between steps with a hand-written integer printer over semihosting:
//!
//! ```text
//! JFB-LEAN 1
//! ELEMENT <f32|f16|int8>
//! STACK <bytes>        (stack of the control calls, beyond the caller's frames)
//! S <instructions>     (one per control step)
//! END
//! ```
//!
//! Instructions are SysTick ticks × 40 under `qemu -icount shift=0` (as in the PIL image).
#![no_std]
#![no_main]

use core::ptr::addr_of_mut;

use controller_core::controller::{ControlError, ControlOutput, WarmStart};
use controller_core::Problem;
use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};

mod shape {
    #![allow(dead_code)] // the lean image has no f64 plant (`Plant`)
    include!(concat!(env!("OUT_DIR"), "/shape.rs"));
}
use shape::{Ctrl, ELEMENT, INITIAL_STATE_F32, M, METHOD, N, STEPS};

static BLOB: &[u8] = controller_core::include_blob!(concat!(env!("OUT_DIR"), "/controller.blob"));

/// The device's interrupt vectors: the 32 of the MPS2 boards' CMSDK subsystem (AN385,
/// AN386), all bound to the default handler; the image enables none. Without its
/// `device` feature, cortex-m-rt fills the architectural maximum of 240 (960 B of
/// flash); a board's device crate sizes the table to its device, as this does.
#[link_section = ".vector_table.interrupts"]
#[no_mangle]
pub static __INTERRUPTS: [unsafe extern "C" fn(); 32] = {
    extern "C" {
        fn DefaultHandler();
    }
    [DefaultHandler; 32]
};

/// Instructions per SysTick tick under `-icount shift=0` on mps2-an386.
const INSTRUCTIONS_PER_TICK: u32 = 40;
/// Fill pattern of the unused stack.
const PAINT: u32 = 0x5AFE_C0DE;

extern "C" {
    static mut __sheap: u32;
    static _stack_start: u32;
}

/// Fills the free stack below a margin under the live stack pointer with [`PAINT`].
fn paint_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    // SAFETY: between the end of static RAM (`__sheap`, no heap) and 256 bytes below
    // the live stack pointer nothing is live; word-aligned volatile writes.
    unsafe {
        let mut p = addr_of_mut!(__sheap);
        let end = (sp - 256) as *mut u32;
        while p < end {
            p.write_volatile(PAINT);
            p = p.add(1);
        }
    }
}

/// Bytes of stack ever used, from the top of RAM to the lowest overwritten word.
fn stack_high_water() -> usize {
    // SAFETY: reads the painted region word by word (see `paint_stack`).
    unsafe {
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let mut p = addr_of_mut!(__sheap) as *const u32;
        while (p as usize) < top && p.read_volatile() == PAINT {
            p = p.add(1);
        }
        top - p as usize
    }
}

/// Writes bytes to the host's standard output (ignored if there is none).
fn put(bytes: &[u8]) {
    if let Ok(mut out) = hio::hstdout() {
        let _ = out.write_all(bytes);
    }
}

/// Writes `tag`, a space, `value` in decimal and a newline, in one semihosting call.
fn put_record(tag: &[u8], value: u32) {
    let mut line = [0u8; 32];
    let mut len = 0;
    for &b in tag.iter().take(line.len() - 12) {
        line[len] = b;
        len += 1;
    }
    line[len] = b' ';
    len += 1;
    let mut digits = [0u8; 10];
    let mut n = value;
    let mut count = 0;
    loop {
        digits[count] = b'0' + (n % 10) as u8;
        count += 1;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    for &d in digits[..count].iter().rev() {
        line[len] = d;
        len += 1;
    }
    line[len] = b'\n';
    len += 1;
    put(&line[..len]);
}

fn fail(msg: &[u8]) -> ! {
    put(b"ERROR ");
    put(msg);
    put(b"\n");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    fail(b"panic")
}

/// One control call, in a frame of its own: with LTO the controller would otherwise be
/// inlined into `main`, whose frame (measured as the caller's) would then hold the
/// controller's buffers.
#[inline(never)]
fn control_step(
    controller: &Ctrl,
    t: f32,
    z: &[f32; N],
    warm: &mut WarmStart<f32, M>,
) -> Result<ControlOutput<f32, M>, ControlError> {
    controller.control(t, core::hint::black_box(z), warm)
}

#[entry]
fn main() -> ! {
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail(b"peripherals already taken")
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    let controller = match Ctrl::from_blob(BLOB) {
        Ok(mut c) => {
            c.set_method(METHOD);
            c
        }
        Err(_) => fail(b"the embedded blob does not match the compiled controller"),
    };
    put(b"JFB-LEAN 1\nELEMENT ");
    put(ELEMENT.as_bytes());
    put(b"\n");

    let plant = controller.problem();
    // In f32: the same step as the quotient in f64 rounded to f32 (double rounding of
    // a quotient through 53 bits cannot differ), without software double division.
    let h = plant.horizon() / STEPS.max(1) as f32;
    let mut z = INITIAL_STATE_F32;
    let mut f = [0.0f32; N];
    let mut warm = WarmStart::<f32, M>::new();

    // Stack of the control calls: the first (cold) step on a freshly painted stack,
    // minus what the caller's frames already use.
    paint_stack();
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let in_use = top - cortex_m::register::msp::read() as usize;
    for k in 0..STEPS {
        let t = k as f32 * h;
        let start = SYST::get_current();
        let result = control_step(&controller, t, &z, &mut warm);
        let ticks = start.wrapping_sub(SYST::get_current()) & 0x00FF_FFFF;
        if k == 0 {
            // Before any output call has run.
            put_record(b"STACK", stack_high_water().saturating_sub(in_use) as u32);
        }
        let Ok(ctl) = result else {
            fail(b"control failed")
        };
        put_record(b"S", ticks * INSTRUCTIONS_PER_TICK);
        if plant.dynamics(t, &z, &ctl.u, &mut f).is_err() {
            fail(b"plant dimension mismatch");
        }
        for (zi, fi) in z.iter_mut().zip(&f) {
            *zi += h * fi;
        }
    }
    put(b"END\n");
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}
