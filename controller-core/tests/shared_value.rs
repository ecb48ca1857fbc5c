//! A value network shared over a problem's blocks (`value_net::shared`): which networks
//! are shared, that the bicycles' blocks are the same problem in their centres' frames,
//! the gradient against finite differences, and blobs of shared networks through the
//! run-time controller, the compiled one (firmware's) and the work bound.

mod common;

use common::{provenance, random_params, to_f32, SplitMix};
use controller_core::blob::{encode, AlignedBytes, BlobHeader};
use controller_core::controller::{Controller, RuntimeController};
use controller_core::limits::{network_units, work_bound};
use controller_core::value_net::shared::{self, network_blocks};
use controller_core::value_net::RuntimeValueNetwork;
use controller_core::{
    Bicycles, BlobError, FixedPointSettings, NetworkShape, Problem, ProblemModel, Quadrotor,
    Termination,
};

#[test]
fn a_network_is_shared_only_over_the_problems_own_blocks() {
    // d = n + 1: the whole state; d = n/K + 1: the problem's K blocks; nothing else.
    assert_eq!(network_blocks(400, 5, 401), Some(1));
    assert_eq!(network_blocks(400, 5, 81), Some(5));
    assert_eq!(network_blocks(400, 1, 81), None);
    assert_eq!(network_blocks(400, 4, 81), None);
    assert_eq!(network_blocks(400, 3, 134), None); // 3 does not divide 400
    assert_eq!(network_blocks(usize::MAX, 1, 0), None);
    // The bicycles: their circles, when those are of equal size.
    let blocks = |b: Bicycles<f64>| Problem::<f64>::value_blocks(&b);
    assert_eq!(blocks(Bicycles::new(5)), 1);
    assert_eq!(blocks(Bicycles::new(20)), 1);
    assert_eq!(blocks(Bicycles::new(100)), 5);
    assert_eq!(blocks(Bicycles::new(1000)), 50);
    assert_eq!(blocks(Bicycles::new(50)), 1); // 3 circles of 17, 17 and 16
    let one = Bicycles {
        circles: 1,
        ..Bicycles::new(100)
    };
    assert_eq!(blocks(one), 1);
    assert_eq!(
        Problem::<f64>::value_blocks(&Quadrotor::<f64>::default()),
        1
    );
    // Offsets: wrong index or length are errors, and problems without blocks have zero
    // offsets.
    let b = Bicycles::<f64>::new(100);
    assert!(b.block_offset(5, &mut [0.0; 80]).is_err());
    assert!(b.block_offset(0, &mut [0.0; 79]).is_err());
    let mut o = [1.0; 12];
    Quadrotor::<f64>::default().block_offset(0, &mut o).unwrap();
    assert!(o.iter().all(|&x| x == 0.0));
}

/// In its centre's frame every circle of equal size is the same circle swap: the same
/// starts, goals and references for its j-th bicycle. That is what makes one network
/// right for all of them.
#[test]
fn each_circle_in_its_centres_frame_is_the_same_circle_swap() {
    for count in [100usize, 1000] {
        let b = Bicycles::<f64>::new(count);
        let k = Problem::<f64>::value_blocks(&b);
        let per = count / k;
        let mut offset = vec![0.0; 4 * per];
        let mut first = Vec::new();
        for c in 0..k {
            b.block_offset(c, &mut offset).unwrap();
            for j in 0..per {
                let lane = b.lane(c * per + j);
                let (ox, oy) = (offset[4 * j], offset[4 * j + 1]);
                assert_eq!((offset[4 * j + 2], offset[4 * j + 3]), (0.0, 0.0));
                let local = [
                    lane.start[0] - ox,
                    lane.start[1] - oy,
                    lane.goal[0] - ox,
                    lane.goal[1] - oy,
                    lane.heading,
                    lane.speed,
                ];
                if c == 0 {
                    first.push(local);
                } else {
                    for (x, y) in local.iter().zip(&first[j]) {
                        assert!((x - y).abs() <= 1e-12, "{count}: circle {c}, bicycle {j}");
                    }
                }
            }
        }
    }
}

fn block_shape(nb: usize) -> NetworkShape {
    NetworkShape {
        input_dim: nb + 1,
        width: 8,
        depth: 3,
        rank: 4,
    }
}

fn state(problem: &Bicycles<f64>, seed: u64) -> Vec<f64> {
    let n = Problem::<f64>::state_dim(problem);
    let mut z = vec![0.0; n];
    problem.initial_mean(&mut z).unwrap();
    let mut rng = SplitMix(seed);
    for x in &mut z {
        *x += 0.2 * rng.normal();
    }
    z
}

#[test]
fn the_shared_gradient_matches_finite_differences() {
    let problem = Bicycles::<f64>::new(40); // 2 circles of 20: K = 2, n_b = 80
    let shape = block_shape(80);
    let params = random_params(&shape, 7, 1.0);
    let net = RuntimeValueNetwork::new(shape, &params).unwrap();
    let mut scratch = vec![0.0; shared::scratch_len(&shape)];
    let (t, z) = (1.3, state(&problem, 8));
    let mut g = vec![0.0; 160];
    let r = shared::value_gradient(&net, &problem, 2, t, &z, &mut g, &mut scratch).unwrap();
    let mut value = |t: f64, z: &[f64]| {
        let mut g = vec![0.0; 160];
        shared::value_gradient(&net, &problem, 2, t, z, &mut g, &mut scratch)
            .unwrap()
            .value
    };
    let mut worst: f64 = 0.0;
    for i in 0..160 {
        let h = 1e-6 * (1.0 + z[i].abs());
        let (mut up, mut down) = (z.clone(), z.clone());
        up[i] += h;
        down[i] -= h;
        let fd = (value(t, &up) - value(t, &down)) / (2.0 * h);
        worst = worst.max((fd - g[i]).abs() / (1.0 + g[i].abs()));
    }
    let h = 1e-6;
    let fd_t = (value(t + h, &z) - value(t - h, &z)) / (2.0 * h);
    worst = worst.max((fd_t - r.time_derivative).abs() / (1.0 + fd_t.abs()));
    assert!(worst <= 1e-7, "worst relative error {worst:e}");
    // The sum over the two blocks, each through the network in its own frame.
    let mut offset = vec![0.0; 80];
    let mut sum = 0.0;
    for k in 0..2 {
        problem.block_offset(k, &mut offset).unwrap();
        let zk: Vec<f64> = z[80 * k..80 * (k + 1)]
            .iter()
            .zip(&offset)
            .map(|(x, o)| x - o)
            .collect();
        let mut gk = vec![0.0; 80];
        let mut s = vec![0.0; RuntimeValueNetwork::<f64>::scratch_len(&shape)];
        sum += net.value_gradient(t, &zk, &mut gk, &mut s).unwrap().value;
        assert_eq!(&gk[..], &g[80 * k..80 * (k + 1)]);
    }
    assert_eq!(sum, r.value);
    // Wrong lengths and a non-finite state are errors, not panics.
    assert!(shared::value_gradient(&net, &problem, 2, t, &z[1..], &mut g, &mut scratch).is_err());
    assert!(shared::value_gradient(&net, &problem, 3, t, &z, &mut g, &mut scratch).is_err());
    assert!(shared::value_gradient(&net, &problem, 2, t, &z, &mut g, &mut scratch[1..]).is_err());
    let mut bad = z.clone();
    bad[100] = f64::NAN;
    assert!(shared::value_gradient(&net, &problem, 2, t, &bad, &mut g, &mut scratch).is_err());
}

fn shared_header(problem: ProblemModel<f64>, input_dim: usize) -> Result<BlobHeader, BlobError> {
    let header = BlobHeader::new(
        problem,
        NetworkShape {
            input_dim,
            ..block_shape(input_dim - 1)
        },
        FixedPointSettings::bicycles(),
        provenance(),
    )?;
    header.validate()?;
    Ok(header)
}

#[test]
fn a_shared_blob_runs_in_both_controllers_and_nowhere_it_does_not_fit() {
    let problem = Bicycles::<f64>::new(40);
    let header = shared_header(ProblemModel::Bicycles(problem), 81).unwrap();
    // The work bound counts the network once per block.
    let bound = work_bound(&header).unwrap();
    assert_eq!(
        bound.network_units,
        2 * network_units(&header.network).unwrap()
    );
    let params = random_params(&header.network, 3, 0.5);
    let bytes = AlignedBytes::from(encode(&header, &to_f32(&params)).unwrap());
    let c32 = RuntimeController::<f32, ProblemModel<f32>>::from_blob(bytes.as_bytes()).unwrap();
    let c64 =
        RuntimeController::<f64, ProblemModel<f64>>::from_parts(header.clone(), &params).unwrap();
    assert_eq!((c32.blocks(), c64.blocks()), (2, 2));
    let z = state(&problem, 4);
    let z32: Vec<f32> = z.iter().map(|&x| x as f32).collect();
    let (mut u32_, mut u64_) = (vec![0.0f32; 80], vec![0.0f64; 80]);
    let mut s32 = vec![0.0f32; c32.scratch_len()];
    let mut s64 = vec![0.0f64; c64.scratch_len()];
    let a = c32.control(0.5, &z32, &mut u32_, &mut s32).unwrap();
    let b = c64.control(0.5, &z, &mut u64_, &mut s64).unwrap();
    assert_eq!(a.termination, Termination::Converged);
    assert_eq!(b.termination, Termination::Converged);
    for (x, y) in u32_.iter().zip(&u64_) {
        assert!(
            (f64::from(*x) - y).abs() <= 1e-3 * y.abs().max(1e-1),
            "{x} vs {y}"
        );
    }
    // The f64 controller's p is the shared gradient (its value is φ).
    let net = RuntimeValueNetwork::new(header.network, &params).unwrap();
    let mut g = vec![0.0; 160];
    let mut scratch = vec![0.0; shared::scratch_len(&header.network)];
    let r = shared::value_gradient(&net, &problem, 2, 0.5, &z, &mut g, &mut scratch).unwrap();
    assert_eq!(r.value, b.value);
    // A non-finite state gives the fallback.
    let mut bad = z32.clone();
    bad[120] = f32::INFINITY;
    let r = c32.control(0.5, &bad, &mut u32_, &mut s32).unwrap();
    assert_eq!(r.termination, Termination::NonFinite);
    // The compiled controller (firmware) with D = N/K + 1: the same controls.
    let compiled =
        Controller::<f32, Bicycles<f32>, 160, 80, 81, 8, 3, 4>::from_blob(bytes.as_bytes())
            .unwrap();
    let z_arr: [f32; 160] = z32.clone().try_into().unwrap();
    let c = compiled.control_cold(0.5, &z_arr).unwrap();
    let mut u_rt = vec![0.0f32; 80];
    let rt = c32.control(0.5, &z32, &mut u_rt, &mut s32).unwrap();
    assert_eq!(c.termination, rt.termination);
    for (x, y) in c.u.iter().zip(&u_rt) {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2), "{x} vs {y}");
    }
    assert!((c.value - rt.value).abs() <= 1e-4 * rt.value.abs().max(1.0));
    let mut bad_arr = z_arr;
    bad_arr[7] = f32::NAN;
    let r = compiled.control_cold(0.5, &bad_arr).unwrap();
    assert_eq!(r.termination, Termination::NonFinite);
    // A compiled shape that divides no N is refused before the blob is read.
    assert!(matches!(
        Controller::<f32, Bicycles<f32>, 160, 80, 72, 8, 3, 4>::from_blob(bytes.as_bytes()),
        Err(BlobError::InvalidCompiledShape)
    ));
    assert!(matches!(
        Controller::<f32, Bicycles<f32>, 160, 80, 161, 8, 3, 4>::from_blob(bytes.as_bytes()),
        Err(BlobError::ShapeMismatch { .. })
    ));
    // d = n/K + 1 for a K the problem does not have, and a d − 1 that does not divide n.
    let quad = ProblemModel::Quadrotor(Quadrotor::default());
    let six_shape = NetworkShape {
        input_dim: 7,
        ..block_shape(6)
    };
    assert!(matches!(
        BlobHeader::new(
            quad,
            six_shape,
            FixedPointSettings::quadrotor(),
            provenance()
        ),
        Err(BlobError::DimensionMismatch { .. })
    ));
    // The same header written anyway (12 = 2 × 6 passes without the problem) is refused
    // by every reader that knows the problem.
    let mut six = common::header_for(quad, 8, 3, 4, FixedPointSettings::quadrotor());
    six.network = six_shape;
    six.payload.len = six_shape.param_count().unwrap() as u32;
    assert!(six.validate().is_ok());
    let p6 = random_params(&six_shape, 1, 0.5);
    let b6 = AlignedBytes::from(common::assemble(&six, &to_f32(&p6)));
    assert!(matches!(
        RuntimeController::<f32, ProblemModel<f32>>::from_blob(b6.as_bytes()),
        Err(BlobError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        Controller::<f32, Quadrotor<f32>, 12, 4, 7, 8, 3, 4>::from_blob(b6.as_bytes()),
        Err(BlobError::DimensionMismatch { .. })
    ));
    let wrong = BlobHeader::new(
        ProblemModel::Bicycles(problem),
        NetworkShape {
            input_dim: 71,
            ..block_shape(70)
        },
        FixedPointSettings::bicycles(),
        provenance(),
    );
    assert!(wrong.is_err() || wrong.unwrap().validate().is_err());
}
