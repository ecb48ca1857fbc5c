//! The kernel harness's gradient computed on the host (portable kernels): prints the
//! same lines as the QEMU harness, so that `diff` shows whether the target's assembly
//! path gives the host's bits (docs/perf/cortex-m4.md).
use controller_core::value_net::ValueNetwork;

const D: usize = 13;
const W: usize = 128;
const NTH: usize = 4;
const R: usize = 10;
const P: usize = W * D + W + (NTH - 1) * (W * W + W) + W + R * D + D + 1;

fn main() {
    let mut w = vec![0.0f32; P];
    let mut state: u32 = 12345;
    for wi in w.iter_mut() {
        state = state.wrapping_mul(1664525).wrapping_add(1013904223);
        *wi = ((state >> 8) as f32 / 16777216.0 - 0.5) * 0.2;
    }
    let net = ValueNetwork::<f32, D, W, NTH, R>::new(&w).unwrap();
    let mut z = [0.0f32; 12];
    for (i, zi) in z.iter_mut().enumerate() {
        *zi = 0.3 * (i as f32) - 1.5;
    }
    let mut g = [0.0f32; 12];
    let dt = net.gradient(0.25, &z, &mut g).unwrap();
    println!("dphi/dt bits {:08x}", dt.to_bits());
    for (i, gi) in g.iter().enumerate() {
        println!("grad_z[{}] bits {:08x} = {}", i, gi.to_bits(), gi);
    }
}
