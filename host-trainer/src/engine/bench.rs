//! The epoch benchmark behind the `bench` subcommand: the time of one training epoch
//! (loss and gradient) against the bound that the machine's GEMM throughput sets.
//!
//! # The bound (docs/method.md, "Performance model")
//!
//! Per (sample, step) the gradient pass costs M = 2·d·W + 2·(nTh−1)·W² multiply-adds
//! (d = n + 1) and the second-order pass about 3M, so an epoch of B samples and nt steps
//! is about F = 2 · 4M · B · nt floating-point operations (10.2 GFLOP for the quadrotor
//! preset: B = 50, nt = 250, W = 128, nTh = 4). With G the measured single-thread GEMM
//! throughput for the same shapes (W × W times W × c, c = the chunk's columns) and P
//! parallel workers (threads, at most the number of chunks), no implementation can beat
//! F / (P·G); [`BenchReport::fraction`] is that bound divided by the measured epoch time.

use std::time::Instant;

use controller_core::fixed_point::FixedPointSettings;
use controller_core::{NetworkShape, Problem, TrainingProblem};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{Counters, Engine, EngineConfig, EngineError, GradientMode, DEFAULT_CHUNK_SIZE};
use crate::network::gemm::{gemm_with, GemmScalar, Kernel, MatMut, MatRef};
use crate::network::init::{initial_parameters, InitConfig};

/// What to time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BenchSettings {
    /// Initial states per epoch (B).
    pub batch: usize,
    /// Network width W.
    pub width: usize,
    /// Network depth nTh.
    pub depth: usize,
    /// Rank r of A (`None`: min(10, n + 1)).
    pub rank: Option<usize>,
    /// Timed epochs (the report gives the fastest and the mean).
    pub epochs: usize,
    /// Seed of θ₀ and of the initial states.
    pub seed: u64,
    /// w and A's scale at θ₀.
    pub init: InitConfig,
    /// Gradient mode and solver settings.
    pub mode: GradientMode,
    /// The fixed-point settings.
    pub fixed_point: FixedPointSettings<f64>,
    /// Samples per chunk.
    pub chunk_size: usize,
}

impl BenchSettings {
    /// The quadrotor preset of docs/problems.md: B = 50, W = 128, nTh = 4, jfb, the quadrotor's
    /// fixed-point settings, 3 timed epochs.
    pub fn quadrotor_preset() -> Self {
        Self {
            batch: 50,
            width: 128,
            depth: 4,
            rank: None,
            epochs: 3,
            seed: 0,
            init: InitConfig::PAPER,
            mode: GradientMode::Jfb,
            fixed_point: FixedPointSettings::quadrotor(),
            chunk_size: DEFAULT_CHUNK_SIZE,
        }
    }
}

/// The measurements.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchReport {
    /// B.
    pub batch: usize,
    /// nt.
    pub steps: usize,
    /// The network shape.
    pub shape: NetworkShape,
    /// Rayon threads available.
    pub threads: usize,
    /// Parallel workers that can be busy: min(threads, chunks).
    pub workers: usize,
    /// Fastest epoch (s).
    pub epoch_seconds: f64,
    /// Mean epoch (s).
    pub mean_epoch_seconds: f64,
    /// F, the epoch's floating-point operations by the performance model.
    pub model_flops: f64,
    /// F / fastest epoch, in GFLOP/s.
    pub achieved_gflops: f64,
    /// Single-thread GEMM throughput for W × W · W × c, c = chunk columns (GFLOP/s).
    pub gemm_gflops: f64,
    /// Single-thread GEMM throughput for W × W · W × 2c (the second-order pass's shape).
    pub gemm_gflops_double: f64,
    /// Single-thread GEMM throughput for W × W · W × B (the whole batch in one product).
    pub gemm_gflops_batch: f64,
    /// The bound F / (workers · gemm_gflops) in seconds.
    pub bound_seconds: f64,
    /// bound_seconds / epoch_seconds (1 = at the GEMM bound; the target is ≥ 1/3).
    pub fraction: f64,
    /// The best single-thread f64 GEMM rate measured at any shape of [`MACHINE_SHAPES`].
    pub machine: MachineGemm,
    /// Cores of the machine (`available_parallelism`).
    pub cores: usize,
    /// The machine bound: F / (cores · machine.gflops), in seconds. Unlike
    /// [`bound_seconds`](Self::bound_seconds) it does not depend on the shapes the
    /// trainer chooses, so better batching or kernels count as progress against it.
    pub machine_bound_seconds: f64,
    /// The best single-thread GEMM rate in the arithmetic the products run in (f32 for
    /// f32 products: about twice the f64 rate on this hardware; [`machine`](Self::machine)
    /// for f64), at any shape of [`MACHINE_SHAPES`] and by any linked kernel.
    pub arithmetic: MachineGemm,
    /// The bound of the products' own arithmetic: F / (cores · arithmetic.gflops), in
    /// seconds (issue 26: an epoch is judged against the peak of what it computes in).
    pub arithmetic_bound_seconds: f64,
    /// The epoch's loss (a sanity check that it did real work).
    pub loss: f64,
    /// Counters of the last epoch.
    pub counters: Counters,
    /// The arithmetic of the products (`network::precision`).
    pub precision: crate::network::Precision,
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.shape;
        writeln!(
            f,
            "epoch: B = {}, nt = {}, W = {}, nTh = {}, d = {}; {} threads, {} busy",
            self.batch, self.steps, s.width, s.depth, s.input_dim, self.threads, self.workers
        )?;
        writeln!(
            f,
            "time: {:.3} s/epoch (fastest), {:.3} s mean; {:.2} GFLOP by the model, {:.1} GFLOP/s achieved",
            self.epoch_seconds,
            self.mean_epoch_seconds,
            self.model_flops * 1e-9,
            self.achieved_gflops
        )?;
        writeln!(
            f,
            "GEMM (1 thread): {:.1} GFLOP/s at {}×{}·{}×c (c = chunk), {:.1} at 2c, {:.1} at B",
            self.gemm_gflops,
            s.width,
            s.width,
            s.width,
            self.gemm_gflops_double,
            self.gemm_gflops_batch
        )?;
        writeln!(
            f,
            "machine: best f64 GEMM {:.1} GFLOP/s (1 thread, {}×{}·{}×{}, {}), {} cores: bound {:.3} s/epoch",
            self.machine.gflops,
            self.machine.rows,
            self.machine.inner,
            self.machine.inner,
            self.machine.cols,
            self.machine.kernel,
            self.cores,
            self.machine_bound_seconds
        )?;
        writeln!(
            f,
            "{0} products: best {0} GEMM {1:.1} GFLOP/s (1 thread, {2}×{3}·{3}×{4}, {5}), {6} cores: bound {7:.3} s/epoch ({8:.1}× it)",
            self.precision.product_element(),
            self.arithmetic.gflops,
            self.arithmetic.rows,
            self.arithmetic.inner,
            self.arithmetic.cols,
            self.arithmetic.kernel,
            self.cores,
            self.arithmetic_bound_seconds,
            self.arithmetic_ratio()
        )?;
        write!(
            f,
            "bound at the trainer's shapes: {:.3} s/epoch; fraction of the GEMM bound {:.2} ({:.1}× the bound); fixed point: mean {:.1}, max {} iterations",
            self.bound_seconds,
            self.fraction,
            1.0 / self.fraction,
            self.counters.mean_fixed_point_iterations(),
            self.counters.max_fixed_point_iterations
        )
    }
}

impl BenchReport {
    /// The epoch over the machine bound (1 = at the bound).
    pub fn machine_ratio(&self) -> f64 {
        self.epoch_seconds / self.machine_bound_seconds
    }

    /// The epoch over the bound of its own arithmetic (1 = at the bound).
    pub fn arithmetic_ratio(&self) -> f64 {
        self.epoch_seconds / self.arithmetic_bound_seconds
    }

    /// One line for a preset: the epoch against the bound of its own arithmetic, then
    /// against the f64 machine bound, ending in "(N× the machine bound)".
    pub fn preset_line(&self, name: &str) -> String {
        let arithmetic = self.precision.product_element();
        let activations = if self.precision.single_activations() {
            ", f32 activations"
        } else {
            ""
        };
        format!(
            "{name}: {:.3} s/epoch ({arithmetic} products{activations}); {arithmetic} bound {:.3} s ({} cores × {:.1} GFLOP/s, {arithmetic} GEMM at {}×{}·{}×{} by {}) ({:.1}× the {arithmetic} bound); machine bound {:.3} s = {:.2} GFLOP / ({} cores × {:.1} GFLOP/s, f64 GEMM at {}×{}·{}×{} by {}) ({:.1}× the machine bound)",
            self.epoch_seconds,
            self.arithmetic_bound_seconds,
            self.cores,
            self.arithmetic.gflops,
            self.arithmetic.rows,
            self.arithmetic.inner,
            self.arithmetic.inner,
            self.arithmetic.cols,
            self.arithmetic.kernel,
            self.arithmetic_ratio(),
            self.machine_bound_seconds,
            self.model_flops * 1e-9,
            self.cores,
            self.machine.gflops,
            self.machine.rows,
            self.machine.inner,
            self.machine.inner,
            self.machine.cols,
            self.machine.kernel,
            self.machine_ratio()
        )
    }
}

/// The best f64 GEMM rate found over [`MACHINE_SHAPES`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct MachineGemm {
    /// Single-thread GFLOP/s.
    pub gflops: f64,
    /// Rows of the left factor at the best shape.
    pub rows: usize,
    /// The inner dimension.
    pub inner: usize,
    /// Columns of the right factor.
    pub cols: usize,
    /// The kernel that reached it ([`Kernel::name`]).
    pub kernel: &'static str,
}

/// The shapes (square W × W times W × c) over which the machine's GEMM rate is the best:
/// the trainer's own (W = 128, c = 25 … 300) and larger ones, where the kernel is at
/// its peak.
pub const MACHINE_SHAPES: [(usize, usize); 7] = [
    (128, 25),
    (128, 50),
    (128, 100),
    (128, 300),
    (256, 256),
    (384, 384),
    (512, 512),
];

/// The best single-thread f64 GEMM rate over [`MACHINE_SHAPES`] and every kernel the
/// trainer links ([`Kernel::ALL`]): the machine's rate, not only that of the kernel the
/// f64 products happen to use.
pub fn machine_gemm() -> MachineGemm {
    machine_gemm_in::<f64>()
}

/// [`machine_gemm`] in the arithmetic `T` (f32 or f64).
pub fn machine_gemm_in<T: GemmScalar + controller_core::Real>() -> MachineGemm {
    Kernel::ALL
        .iter()
        .flat_map(|&kernel| {
            MACHINE_SHAPES.iter().map(move |&(w, c)| MachineGemm {
                gflops: gemm_throughput_in::<T>(kernel, w, c),
                rows: w,
                inner: w,
                cols: c,
                kernel: kernel.name(),
            })
        })
        .filter(|m| m.gflops.is_finite())
        .fold(
            MachineGemm {
                gflops: f64::MIN_POSITIVE,
                rows: 0,
                inner: 0,
                cols: 0,
                kernel: "none",
            },
            |best, m| if m.gflops > best.gflops { m } else { best },
        )
}

/// Floating-point operations of one epoch by docs/method.md's model: 2 · 4M · B · nt with
/// M = 2·d·W + 2·(nTh−1)·W².
pub fn model_flops(shape: NetworkShape, batch: usize, steps: usize) -> f64 {
    let (d, w, l) = (
        shape.input_dim as f64,
        shape.width as f64,
        shape.depth.saturating_sub(1) as f64,
    );
    let m = 2.0 * d * w + 2.0 * l * w * w;
    2.0 * 4.0 * m * batch as f64 * steps as f64
}

/// Best-of single-thread GEMM throughput (GFLOP/s) of a row-major W × W matrix times a
/// column-major W × c batch, the shape of every residual layer, by the f64 products'
/// kernel.
pub fn gemm_throughput(width: usize, cols: usize) -> f64 {
    gemm_throughput_with(<f64 as GemmScalar>::KERNEL, width, cols)
}

/// [`gemm_throughput`] by a chosen kernel.
pub fn gemm_throughput_with(kernel: Kernel, width: usize, cols: usize) -> f64 {
    gemm_throughput_in::<f64>(kernel, width, cols)
}

/// [`gemm_throughput_with`] in the arithmetic `T`.
pub fn gemm_throughput_in<T: GemmScalar + controller_core::Real>(
    kernel: Kernel,
    width: usize,
    cols: usize,
) -> f64 {
    let a: Vec<T> = (0..width * width)
        .map(|i| T::from_f64(((i % 17) as f64 - 8.0) * 0.01))
        .collect();
    let b: Vec<T> = (0..width * cols)
        .map(|i| T::from_f64(((i % 13) as f64 - 6.0) * 0.01))
        .collect();
    let mut c = vec![T::from_f64(0.0); width * cols];
    let flops = 2.0 * (width * width * cols) as f64;
    let reps = ((2e8 / flops) as usize).clamp(20, 100_000);
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let start = Instant::now();
        for _ in 0..reps {
            let ok = MatRef::row_major(&a, width, width).and_then(|ar| {
                let br = MatRef::col_major(&b, width, cols)?;
                gemm_with(
                    kernel,
                    T::from_f64(1.0),
                    ar,
                    br,
                    T::from_f64(0.0),
                    MatMut::col_major(&mut c, width, cols)?,
                )
            });
            if ok.is_err() {
                return f64::NAN;
            }
        }
        best = best.min(start.elapsed().as_secs_f64() / reps as f64);
        std::hint::black_box(&c);
    }
    flops / best * 1e-9
}

/// Times `settings.epochs` epochs of loss + gradient on `problem` and compares them with
/// the GEMM bound. Runs on the current rayon pool.
pub fn bench_epoch<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    settings: &BenchSettings,
) -> Result<BenchReport, EngineError> {
    let n = problem.state_dim();
    let shape = NetworkShape {
        input_dim: n + 1,
        width: settings.width,
        depth: settings.depth,
        rank: settings.rank.unwrap_or((n + 1).min(10)),
    };
    if settings.batch == 0 || settings.epochs == 0 {
        return Err(EngineError::Settings(
            "bench needs a batch and at least one epoch",
        ));
    }
    let config = EngineConfig {
        chunk_size: settings.chunk_size,
        ..EngineConfig::new(settings.mode, settings.fixed_point)
    };
    bench_engine(problem, shape, settings, config)
}

/// [`bench_epoch`] with the engine configuration given in full (a training preset's:
/// its solve method, damping and penalties); `settings` gives B, the epochs, the seed and
/// θ₀'s initialisation, and `config.chunk_size` the chunks.
pub fn bench_engine<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    shape: NetworkShape,
    settings: &BenchSettings,
    config: EngineConfig,
) -> Result<BenchReport, EngineError> {
    if settings.batch == 0 || settings.epochs == 0 {
        return Err(EngineError::Settings(
            "bench needs a batch and at least one epoch",
        ));
    }
    let theta = initial_parameters(shape, settings.seed, settings.init)?;
    let states = sample_states(problem, settings.batch, settings.seed)?;
    let engine = Engine::new(problem, shape, &theta, config)?;

    // One untimed epoch warms caches and the thread pool.
    let mut last = engine.loss_and_gradient(&states)?;
    let mut times = Vec::with_capacity(settings.epochs);
    for _ in 0..settings.epochs {
        let start = Instant::now();
        last = engine.loss_and_gradient(&states)?;
        times.push(start.elapsed().as_secs_f64());
    }
    let epoch_seconds = times.iter().copied().fold(f64::INFINITY, f64::min);
    let mean_epoch_seconds = times.iter().sum::<f64>() / times.len() as f64;

    let chunk_cols = config.chunk_size.min(settings.batch);
    let chunks = settings.batch.div_ceil(config.chunk_size.max(1));
    let threads = rayon::current_num_threads();
    let workers = threads.min(chunks).max(1);
    let gemm_gflops = gemm_throughput(shape.width, chunk_cols);
    let gemm_gflops_double = gemm_throughput(shape.width, 2 * chunk_cols);
    let gemm_gflops_batch = gemm_throughput(shape.width, settings.batch);
    let model = model_flops(shape, settings.batch, problem.steps());
    let bound_seconds = model / (workers as f64 * gemm_gflops * 1e9);
    // The machine's rates do not depend on the preset: one sweep per process.
    static MACHINE: std::sync::OnceLock<MachineGemm> = std::sync::OnceLock::new();
    static MACHINE_F32: std::sync::OnceLock<MachineGemm> = std::sync::OnceLock::new();
    let machine = *MACHINE.get_or_init(machine_gemm);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let machine_bound_seconds = model / (cores as f64 * machine.gflops * 1e9);
    let arithmetic = match config.precision {
        crate::network::Precision::F64 => machine,
        crate::network::Precision::F32 | crate::network::Precision::F32Act => {
            *MACHINE_F32.get_or_init(machine_gemm_in::<f32>)
        }
    };
    let arithmetic_bound_seconds = model / (cores as f64 * arithmetic.gflops * 1e9);
    Ok(BenchReport {
        batch: settings.batch,
        steps: problem.steps(),
        shape,
        threads,
        workers,
        epoch_seconds,
        mean_epoch_seconds,
        model_flops: model,
        achieved_gflops: model / epoch_seconds * 1e-9,
        gemm_gflops,
        gemm_gflops_double,
        gemm_gflops_batch,
        bound_seconds,
        fraction: bound_seconds / epoch_seconds,
        machine,
        cores,
        machine_bound_seconds,
        arithmetic,
        arithmetic_bound_seconds,
        loss: last.loss,
        counters: last.counters,
        precision: config.precision,
    })
}

/// A training preset as it trains: its problem, network shape, θ₀ (the preset's
/// initialisation, `seed`), its engine configuration (gradient mode, solve method, f32 or
/// f64 products) and `batch` initial states from ρ. What the epoch benchmark
/// (`benches/training.rs`) and the instruction-count gate (`examples/instruction_gate.rs`)
/// run, so that both measure what `train` runs.
pub struct PresetWorkload {
    /// The resolved configuration.
    pub setup: crate::training::Setup,
    /// θ₀.
    pub theta: Vec<f64>,
    /// The initial states, `batch` × n, row by row.
    pub states: Vec<f64>,
}

impl PresetWorkload {
    /// The preset of `problem` (`TrainConfig::preset`) with `batch` states.
    pub fn new(
        problem: crate::config::ProblemConfig,
        batch: usize,
        seed: u64,
    ) -> Result<Self, crate::Error> {
        let config = crate::config::TrainConfig::preset(problem);
        let setup = crate::training::Setup::new(&config)?;
        let theta = initial_parameters(setup.shape, seed, config.network.init)?;
        let states = sample_states(&setup.model, batch, seed)?;
        Ok(Self {
            setup,
            theta,
            states,
        })
    }

    /// The engine `train` builds for this preset, at θ₀.
    pub fn engine(
        &self,
    ) -> Result<Engine<'_, host_support::problems::HostProblem<f64>>, EngineError> {
        Engine::new(
            &self.setup.model,
            self.setup.shape,
            &self.theta,
            self.setup.engine_config(self.setup.mode),
        )
    }
}

/// One epoch with the hand-written derivatives against the same epoch with every
/// derivative from forward-mode AD ([`controller_core::autodiff::Autodiff`]): the cost of
/// giving a model only its primal methods.
#[derive(Clone, Debug, PartialEq)]
pub struct AutodiffBench {
    /// Fastest hand-written epoch (s).
    pub hand_seconds: f64,
    /// Fastest epoch with the AD derivatives (s).
    pub autodiff_seconds: f64,
    /// Timed epochs of each (interleaved: hand-written, AD, hand-written, …).
    pub epochs: usize,
    /// |loss_AD − loss| / |loss| of the untimed first epoch.
    pub loss_difference: f64,
    /// max_i |∇_θ_AD − ∇_θ|_i / max_i |∇_θ|_i of the untimed first epoch.
    pub gradient_difference: f64,
}

impl AutodiffBench {
    /// The AD epoch over the hand-written one.
    pub fn ratio(&self) -> f64 {
        self.autodiff_seconds / self.hand_seconds
    }

    /// `autodiff NAME: X s per epoch hand-written, Y s with automatic differentiation
    /// (R×)`, then the gradients' difference.
    pub fn line(&self, name: &str) -> String {
        format!(
            "autodiff {name}: {:.3} s per epoch hand-written, {:.3} s with automatic differentiation ({:.2}×); gradient within {:.1e} of the hand-written (relative to its largest entry), loss within {:.1e}",
            self.hand_seconds,
            self.autodiff_seconds,
            self.ratio(),
            self.gradient_difference,
            self.loss_difference
        )
    }
}

/// [`AutodiffBench`] of `model` under `config`: `settings` gives B, the timed epochs, the
/// seed and θ₀'s initialisation. The model is wrapped in
/// [`controller_core::autodiff::Autodiff`], so that the rollout's solve and the adjoint
/// take every derivative from AD; the hand-written epoch runs exactly as
/// [`bench_engine`]'s. Each engine runs one untimed epoch first (which also gives the
/// differences), then the timed epochs alternate between the two, so that a load that
/// comes and goes weighs on both alike.
pub fn bench_autodiff(
    model: &controller_core::ProblemModel<f64>,
    shape: NetworkShape,
    settings: &BenchSettings,
    config: EngineConfig,
) -> Result<AutodiffBench, EngineError> {
    use controller_core::autodiff::scratch_len;
    // The wrapper's scratch is a stack array of a length fixed at compile time, and its
    // lanes (seeds per model pass) a constant too: the smallest scratch of a few that
    // fits (the quadrotor, 5 and 20 bicycles), with K = m lanes up to m = 10, so that
    // ∇_u𝓗 is one pass (measured: K = 12 instead of 4 made the quadrotor's epoch
    // 16 % slower, K = 20 instead of 10 the 5 bicycles' 26 %).
    let need = scratch_len(model.state_dim(), model.control_dim());
    if need <= scratch_len(12, 4) {
        compare::<{ scratch_len(12, 4) }, 4>(model, shape, settings, config)
    } else if need <= scratch_len(20, 10) {
        compare::<{ scratch_len(20, 10) }, 10>(model, shape, settings, config)
    } else if need <= scratch_len(80, 40) {
        compare::<{ scratch_len(80, 40) }, 10>(model, shape, settings, config)
    } else {
        Err(EngineError::Settings(
            "the autodiff bench supports problems up to 20 bicycles (n = 80, m = 40)",
        ))
    }
}

/// [`bench_autodiff`] with a scratch of `L` entries and `K` lanes.
fn compare<const L: usize, const K: usize>(
    model: &controller_core::ProblemModel<f64>,
    shape: NetworkShape,
    settings: &BenchSettings,
    config: EngineConfig,
) -> Result<AutodiffBench, EngineError> {
    if settings.batch == 0 || settings.epochs == 0 {
        return Err(EngineError::Settings(
            "bench needs a batch and at least one epoch",
        ));
    }
    let ad = controller_core::autodiff::Autodiff::<_, L, K>::new(*model);
    let theta = initial_parameters(shape, settings.seed, settings.init)?;
    let states = sample_states(model, settings.batch, settings.seed)?;
    let hand = Engine::new(model, shape, &theta, config)?;
    let auto = Engine::new(&ad, shape, &theta, config)?;

    let (a, b) = (
        hand.loss_and_gradient(&states)?,
        auto.loss_and_gradient(&states)?,
    );
    let largest = a.gradient.iter().fold(0.0_f64, |acc, g| acc.max(g.abs()));
    let gradient_difference = a
        .gradient
        .iter()
        .zip(&b.gradient)
        .fold(0.0_f64, |acc, (x, y)| acc.max((x - y).abs()))
        / largest;
    let loss_difference = (a.loss - b.loss).abs() / a.loss.abs();

    let (mut hand_seconds, mut autodiff_seconds) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..settings.epochs {
        let start = Instant::now();
        std::hint::black_box(hand.loss_and_gradient(&states)?);
        hand_seconds = hand_seconds.min(start.elapsed().as_secs_f64());
        let start = Instant::now();
        std::hint::black_box(auto.loss_and_gradient(&states)?);
        autodiff_seconds = autodiff_seconds.min(start.elapsed().as_secs_f64());
    }
    Ok(AutodiffBench {
        hand_seconds,
        autodiff_seconds,
        epochs: settings.epochs,
        loss_difference,
        gradient_difference,
    })
}

/// B states from ρ (mean + std · N(0, 1) per coordinate), seeded.
fn sample_states<P: TrainingProblem<f64>>(
    problem: &P,
    batch: usize,
    seed: u64,
) -> Result<Vec<f64>, EngineError> {
    let n = problem.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    problem.initial_mean(&mut mean)?;
    problem.initial_std(&mut std)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_0f57_a7e5);
    let normal = Normal::new(0.0, 1.0).map_err(|_| EngineError::Settings("normal distribution"))?;
    let mut out = Vec::with_capacity(batch * n);
    for _ in 0..batch {
        for (m, s) in mean.iter().zip(&std) {
            out.push(m + s * normal.sample(&mut rng));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_matches_design_figure() {
        // docs/method.md: "about 10 GFLOP" for the quadrotor preset.
        let f = model_flops(NetworkShape::paper(12), 50, 250);
        assert!((f * 1e-9 - 10.16).abs() < 0.01, "{f}");
    }
}
