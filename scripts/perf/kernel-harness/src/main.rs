//! Scratch bare-metal harness: instruction count of one f32 quadrotor `gradient` on a
//! Cortex-M4F (QEMU mps2-an386, `-icount shift=0`), plus the kernel self-check.
//! See docs/perf/cortex-m4.md and scripts/perf/measure-cortex-m4.sh. Not the product
//! firmware (firmware-sim/firmware).
#![no_std]
#![no_main]

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use panic_semihosting as _;

use controller_core::value_net::ValueNetwork;

// The paper's quadrotor shape: d = n + 1 = 13, W = 128, nTh = 4, r = 10.
const D: usize = 13;
const W: usize = 128;
const NTH: usize = 4;
const R: usize = 10;
const P: usize = W * D + W + (NTH - 1) * (W * W + W) + W + R * D + D + 1;

/// Random weights, uniform in [−0.1, 0.1) (the firmware crate's generator), in flash.
const fn weights() -> [f32; P] {
    let mut w = [0.0f32; P];
    let mut state: u32 = 12345;
    let mut i = 0;
    while i < P {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        w[i] = ((state >> 8) as f32 / 16777216.0 - 0.5) * 0.2;
        i += 1;
    }
    w
}

static WEIGHTS: [f32; P] = weights();

/// The measured call (never inlined, so that the exec trace can find it by name).
#[inline(never)]
#[no_mangle]
fn measured_gradient(net: &ValueNetwork<'_, f32, D, W, NTH, R>, z: &[f32], g: &mut [f32]) -> f32 {
    net.gradient(0.25, z, g).unwrap_or(f32::NAN)
}

/// The kernel self-check, also never inlined (its own line in the trace). This is what
/// the firmware's power-on self-test should call.
#[cfg(feature = "self-check")]
#[inline(never)]
#[no_mangle]
fn measured_self_check() -> bool {
    match controller_core::value_net::check_f32_kernels() {
        Ok(()) => true,
        Err(e) => {
            hprintln!("{}", e);
            false
        }
    }
}

/// Lowest address the stack reached: RAM below the stack is painted with a pattern
/// before the measured call, and the first unpainted word afterwards is the high-water
/// mark.
const PAINT: u32 = 0xDEAD_BEEF;

fn paint_stack(bytes: usize) -> (*mut u32, usize) {
    let sp = cortex_m::register::msp::read() as usize;
    let words = bytes / 4;
    let bottom = (sp - 64 - bytes) as *mut u32;
    for i in 0..words {
        // SAFETY: scratch RAM below the current stack pointer, unused (the harness has no
        // heap and 128 KiB RAM; `bytes` is far below that).
        unsafe { bottom.add(i).write_volatile(PAINT) };
    }
    (bottom, words)
}

fn stack_used(bottom: *mut u32, words: usize, sp_before: usize) -> usize {
    for i in 0..words {
        // SAFETY: the same painted region.
        if unsafe { bottom.add(i).read_volatile() } != PAINT {
            return sp_before - (bottom as usize + 4 * i);
        }
    }
    0
}

#[entry]
fn main() -> ! {
    let mut cp = cortex_m::Peripherals::take().unwrap();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();

    #[cfg(feature = "self-check")]
    let ok = measured_self_check();
    #[cfg(not(feature = "self-check"))]
    let ok = true;
    hprintln!("kernel self-check: {}", if ok { "ok" } else { "FAILED" });

    let params: &[f32] = core::hint::black_box(&WEIGHTS[..]);
    let net = ValueNetwork::<f32, D, W, NTH, R>::new(params).unwrap();
    let mut z = [0.0f32; 12];
    for (i, zi) in z.iter_mut().enumerate() {
        *zi = 0.3 * (i as f32) - 1.5;
    }
    let mut g = [0.0f32; 12];
    let (bottom, words) = paint_stack(16 * 1024);
    let sp_before = cortex_m::register::msp::read() as usize;
    let t0 = SYST::get_current();
    let dt = measured_gradient(&net, core::hint::black_box(&z), &mut g);
    let t1 = SYST::get_current();
    let used = stack_used(bottom, words, sp_before);
    let ticks = t0.wrapping_sub(t1) & 0x00FF_FFFF;
    hprintln!("gradient: ticks {} instructions ~{} (ticks x 40) stack {} B", ticks, ticks * 40, used);
    hprintln!("dphi/dt bits {:08x}", dt.to_bits());
    for (i, gi) in g.iter().enumerate() {
        hprintln!("grad_z[{}] bits {:08x} = {}", i, gi.to_bits(), gi);
    }
    debug::exit(if ok { debug::EXIT_SUCCESS } else { debug::EXIT_FAILURE });
    loop {}
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    hprintln!("HardFault: {:?}", ef);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
