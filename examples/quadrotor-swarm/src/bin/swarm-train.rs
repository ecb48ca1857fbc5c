//! `swarm-train`: trains a controller for the quadrotor swarm through host-trainer's
//! library, then scores the deployed law on held-out states against the multi-start
//! open-loop optimum of the same discrete problem, and exports the controller.
//!
//! ```text
//! cargo run --release -p quadrotor-swarm-example --bin swarm-train -- \
//!     --count 6 --epochs 3000 --out /tmp/swarm6
//! ```
//!
//! Writes into `--out`: `metrics.csv` (one row per epoch), `held_out.csv` (per state:
//! closed-loop cost, open-loop optimum, ratio), `weights.json`, `controller_f32.blob`,
//! `controller_f16.blob` and `summary.txt`. Reproducible from `--seed` (the training
//! states, θ₀, the validation and held-out states, the perturbed starts); the numbers
//! do not depend on the thread count (`RAYON_NUM_THREADS`).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use clap::{Parser, ValueEnum};
use controller_core::blob::ElementType;
use controller_core::NetworkShape;
use host_trainer::engine::optimal::OpenLoopSettings;
use host_trainer::engine::GradientMode;
use host_trainer::network::Precision;
use quadrotor_swarm_example::train::{self, Error, ScheduleKind, Settings};
use quadrotor_swarm_example::Swarm;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Mode {
    Jfb,
    JfbDiag,
    Implicit,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Sched {
    Constant,
    Cosine,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Init {
    /// w = 1, A Xavier (the paper's; host-trainer's quadrotor preset).
    Paper,
    /// w = 0, A at a tenth (host-trainer's bicycle preset).
    Small,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
enum Prec {
    F32,
    F64,
}

/// Train, score against the open-loop optimum, export.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Number of quadrotors N (presets: 6, 100).
    #[arg(long, default_value_t = 6)]
    count: usize,
    /// Epochs (Adam steps on the whole training set).
    #[arg(long, default_value_t = 3000)]
    epochs: u64,
    /// Training-set size.
    #[arg(long, default_value_t = 50)]
    batch: usize,
    /// A fresh training set every epoch instead of one fixed set.
    #[arg(long)]
    resample: bool,
    /// Seed of the run.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Adam's initial learning rate.
    #[arg(long, default_value_t = 1e-2)]
    lr: f64,
    /// Learning-rate schedule.
    #[arg(long, value_enum, default_value_t = Sched::Cosine)]
    schedule: Sched,
    /// Final learning rate of the cosine.
    #[arg(long, default_value_t = 1e-4)]
    min_lr: f64,
    /// Network width.
    #[arg(long, default_value_t = 96)]
    width: usize,
    /// Network depth nTh.
    #[arg(long, default_value_t = 3)]
    depth: usize,
    /// Rank r of the quadratic term's A (default min(10, n + 1), the released script's).
    /// The terminal cost is a full-rank quadratic in all n = 12N states, which a rank-10
    /// term cannot carry beyond N = 1.
    #[arg(long)]
    rank: Option<usize>,
    /// Initialisation of w and A.
    #[arg(long, value_enum, default_value_t = Init::Paper)]
    init: Init,
    /// Start the training solves at the previous step's u* (else at 0).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    warm_start: bool,
    /// Gradient mode.
    #[arg(long, value_enum, default_value_t = Mode::Jfb)]
    mode: Mode,
    /// Fixed-point step α (default N/2).
    #[arg(long)]
    alpha: Option<f64>,
    /// Fixed-point tolerance.
    #[arg(long, default_value_t = 1e-3)]
    tol: f64,
    /// Fixed-point iteration cap.
    #[arg(long, default_value_t = 500)]
    max_iter: u32,
    /// Arithmetic of the network's products.
    #[arg(long, value_enum, default_value_t = Prec::F32)]
    precision: Prec,
    /// Validation states.
    #[arg(long, default_value_t = 200)]
    val_size: usize,
    /// Validation interval (epochs).
    #[arg(long, default_value_t = 50)]
    val_every: u64,
    /// Held-out states for the comparison with the optimum (0: skip it).
    #[arg(long, default_value_t = 50)]
    held_out: usize,
    /// Perturbed starts of the open-loop solve besides u = 0 and the controller's.
    #[arg(long, default_value_t = 1)]
    perturbed: usize,
    /// Iteration cap of the open-loop solve.
    #[arg(long, default_value_t = 20_000)]
    opt_max_iter: usize,
    /// Tolerance of the open-loop solve (projected-gradient norm).
    #[arg(long, default_value_t = 1e-8)]
    opt_tol: f64,
    /// Print every this many epochs.
    #[arg(long, default_value_t = 50)]
    print_every: u64,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

fn main() {
    if let Err(e) = run(Args::parse()) {
        eprintln!("swarm-train: {e}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<(), Error> {
    std::fs::create_dir_all(&args.out)?;
    let problem = Swarm::<f64>::with_count(args.count);
    let mut solver = train::solver(args.count);
    if let Some(a) = args.alpha {
        solver.step_size = a;
    }
    solver.tol = args.tol;
    solver.max_iter = args.max_iter;
    let settings = Settings {
        epochs: args.epochs,
        batch: args.batch,
        resample: args.resample,
        seed: args.seed,
        lr: args.lr,
        schedule: match args.schedule {
            Sched::Constant => ScheduleKind::Constant,
            Sched::Cosine => ScheduleKind::Cosine {
                min_lr: args.min_lr,
            },
        },
        shape: {
            let shape = train::shape(args.count, args.width, args.depth);
            NetworkShape {
                rank: args.rank.unwrap_or(shape.rank),
                ..shape
            }
        },
        init: match args.init {
            Init::Paper => host_trainer::engine::InitConfig::PAPER,
            Init::Small => host_trainer::engine::InitConfig::SMALL_GRADIENT,
        },
        solver,
        mode: match args.mode {
            Mode::Jfb => GradientMode::Jfb,
            Mode::JfbDiag => GradientMode::JfbDiagonal,
            Mode::Implicit => GradientMode::Implicit,
        },
        warm_start: if args.warm_start {
            host_trainer::engine::WarmStart::PreviousStep
        } else {
            host_trainer::engine::WarmStart::Zero
        },
        precision: match args.precision {
            Prec::F32 => Precision::F32,
            Prec::F64 => Precision::F64,
        },
        val_size: args.val_size,
        val_every: args.val_every,
    };
    println!(
        "swarm-train: N = {} (n = {}, m = {}), {} epochs, batch {} (resample {}), seed {}, network {}x{} rank {}, \
         {:?}, alpha {}, tol {:e}, lr {:e} {:?}, {:?} products, init {:?}, warm start {:?}, threads {}",
        args.count,
        12 * args.count,
        4 * args.count,
        args.epochs,
        args.batch,
        args.resample,
        args.seed,
        settings.shape.depth,
        settings.shape.width,
        settings.shape.rank,
        settings.mode,
        settings.solver.step_size,
        settings.solver.tol,
        settings.lr,
        settings.schedule,
        settings.precision,
        settings.init,
        settings.warm_start,
        rayon::current_num_threads()
    );
    let mut csv = String::from(
        "epoch,loss,val_loss,lr,seconds,mean_fp_iters,max_fp_iters,iteration_limit_hits,halvings\n",
    );
    let metrics_path = args.out.join("metrics.csv");
    let clock = Instant::now();
    let trained = train::train(&problem, &settings, |r| {
        let _ = writeln!(
            csv,
            "{},{:?},{:?},{:?},{:?},{:?},{},{},{}",
            r.epoch,
            r.loss,
            r.val_loss,
            r.lr,
            r.seconds,
            r.mean_fp_iters,
            r.max_fp_iters,
            r.iteration_limit_hits,
            r.halvings
        );
        if r.epoch % args.print_every.max(1) == 0 || r.epoch == 1 || r.epoch == args.epochs {
            println!(
                "epoch {:>5}  loss {:.6}  val {:.6}  lr {:.2e}  {:.3} s  fp iters {:.1} (max {}, {} at max_iter)  {:.0} s total",
                r.epoch,
                r.loss,
                r.val_loss,
                r.lr,
                r.seconds,
                r.mean_fp_iters,
                r.max_fp_iters,
                r.iteration_limit_hits,
                clock.elapsed().as_secs_f64()
            );
            let _ = std::fs::write(&metrics_path, &csv);
        }
    })?;
    let train_seconds = clock.elapsed().as_secs_f64();
    std::fs::write(&metrics_path, &csv)?;
    let first = trained.rows.first().map_or(f64::NAN, |r| r.loss);
    let last = trained.rows.last().map_or(f64::NAN, |r| r.loss);
    let per_epoch =
        trained.rows.iter().map(|r| r.seconds).sum::<f64>() / trained.rows.len().max(1) as f64;
    let mut summary = String::new();
    writeln!(
        summary,
        "N {}\nepochs {}\nbatch {}\nseed {}\ntraining wall time {:.1} s ({:.4} s per epoch, validation included)\n\
         training loss {:.6} at epoch 1, {:.6} at epoch {} ({:.2}x lower)",
        args.count,
        args.epochs,
        args.batch,
        args.seed,
        train_seconds,
        per_epoch,
        first,
        last,
        args.epochs,
        first / last
    )?;

    // Export.
    let header = train::header(&problem, &settings, last)?;
    std::fs::write(
        args.out.join("weights.json"),
        host_trainer::export::weights_to_json(&header, &trained.params)?,
    )?;
    for (name, element) in [
        ("controller_f32.blob", ElementType::F32Le),
        ("controller_f16.blob", ElementType::F16Le),
    ] {
        std::fs::write(
            args.out.join(name),
            train::blob(&header, &trained.params, element)?,
        )?;
    }

    // Held-out comparison.
    if args.held_out > 0 {
        let clock = Instant::now();
        let states = train::sample(&problem, args.held_out, train::held_out_seed(args.seed))?;
        let (closed, controls) = train::closed_loop(
            &problem,
            settings.shape,
            &trained.params,
            settings.solver,
            &states,
        )?;
        let eval_seconds = clock.elapsed().as_secs_f64();
        let clock = Instant::now();
        let opt = OpenLoopSettings {
            tolerance: args.opt_tol,
            max_iter: args.opt_max_iter,
            ..OpenLoopSettings::default()
        };
        let (optimal, unconverged) = train::open_loop(
            &problem,
            &states,
            Some(&controls),
            args.perturbed,
            args.seed,
            &opt,
        )?;
        let opt_seconds = clock.elapsed().as_secs_f64();
        let mut rows = String::from("index,closed_loop,open_loop,ratio\n");
        for (i, (c, o)) in closed.iter().zip(&optimal).enumerate() {
            writeln!(rows, "{i},{c:?},{o:?},{:?}", c / o)?;
        }
        std::fs::write(args.out.join("held_out.csv"), rows)?;
        let mc = closed.iter().sum::<f64>() / closed.len() as f64;
        let mo = optimal.iter().sum::<f64>() / optimal.len() as f64;
        writeln!(
            summary,
            "held-out states {} (seed {:#x})\nmean closed-loop cost {:.6} (deployed law, {:.1} s)\n\
             mean open-loop optimum {:.6} (best of {} starts, {} not converged to {:e}, {:.1} s)\n\
             ratio {:.5}",
            args.held_out,
            train::held_out_seed(args.seed),
            mc,
            eval_seconds,
            mo,
            2 + args.perturbed,
            unconverged,
            args.opt_tol,
            opt_seconds,
            mc / mo
        )?;
    }
    print!("{summary}");
    std::fs::write(args.out.join("summary.txt"), summary)?;
    Ok(())
}
