//! `fixed-point`: fixed-point iterations and time per control solve along closed-loop
//! rollouts, for several solver variants: u⁰ = 0 against a warm start from the previous
//! step, the preset α against the paper's bicycle step sizes, and the safeguarded Newton
//! solve of [`super::newton`]. Every variant's controls are compared with the
//! preset variant's, so that a faster variant is seen to reach the same fixed points.

use std::time::Instant;

use controller_core::fixed_point::{fixed_point, scratch_len, FixedPointSettings, Termination};
use controller_core::{Problem, TrainingProblem};
use serde::Serialize;

use super::newton;
use super::report::{machine_description, write_results, Machine, Spread};
use super::runs::run_config;
use super::runs::ExperimentProblem;
use super::ExperimentArgs;
use crate::config::{GradMode, TrainConfig};

use crate::engine::{initial_parameters, Engine, EngineConfig, GradientMode, WarmStart};
use crate::error::Error;
use crate::network::{BatchNetwork, GradientOutput, NetworkWorkspace};
use crate::training;
use host_support::figure::{self as plot, Axes, BandPanel, BandSeries};

/// The paper's fixed-point step size for 5 bicycles.
pub const PAPER_ALPHA_BICYCLES5: f64 = 5e-4;
/// The paper's fixed-point step size for 20 bicycles.
pub const PAPER_ALPHA_BICYCLES20: f64 = 1e-4;

// Every record's fields are in alphabetical order, the key order of the files since they
// were written by `json!` (see the `report` module's "Key order").

/// `results.json` of `fixed-point`.
#[derive(Clone, Debug, Serialize)]
pub struct FixedPointResults {
    /// `fixed-point`.
    pub experiment: &'static str,
    /// The figure, relative to `--out`.
    pub figure: &'static str,
    /// The machine.
    pub machine: Machine,
    /// One entry per problem.
    pub problems: Vec<ProblemSolves>,
    /// Whether this is the `--smoke` budget (not a result).
    pub smoke: bool,
}

/// The solves of one problem, every variant on the same (t_k, z_k, p_k).
#[derive(Clone, Debug, Serialize)]
pub struct ProblemSolves {
    /// Where the controller came from: a weights file or the initial network.
    pub controller: String,
    /// The preset's iteration cap of a solve.
    pub max_iter: u32,
    /// The problem: `quadrotor`, `5 bicycles`, …
    pub problem: String,
    /// Closed-loop rollouts (initial states).
    pub rollouts: usize,
    /// Time steps per rollout.
    pub steps: usize,
    /// The residual tolerance of every variant.
    pub tol: f64,
    /// What each variant did.
    pub variants: Vec<VariantStats>,
}

/// The configuration whose problem, network and solver the study uses when no trained
/// run is given: `train`'s own resolution of the problem's flags with jfb and seed 0.
fn train_config(args: &ExperimentArgs, problem: ExperimentProblem) -> Result<TrainConfig, Error> {
    run_config(problem, GradMode::Jfb, 0, args, None, None)
}

/// One solver variant of the fixed-point study.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverVariant {
    /// Step size α (of the gradient map, and of the residual).
    pub alpha: f64,
    /// Warm start from the previous step's control (else u⁰ = 0).
    pub warm: bool,
    /// The safeguarded Newton solve ([`newton::newton_fixed_point`]) instead of
    /// controller-core's gradient iteration.
    pub newton: bool,
}

impl SolverVariant {
    /// Human name.
    pub fn name(&self) -> String {
        format!(
            "{} α={}{}",
            if self.newton { "newton" } else { "gradient" },
            self.alpha,
            if self.warm { ", warm" } else { ", u⁰=0" }
        )
    }
}

/// What one variant did over all solves of a problem (fields in alphabetical order, as
/// `results.json` has them).
#[derive(Clone, Debug, Serialize)]
pub struct VariantStats {
    /// α.
    pub alpha: f64,
    /// Number of solves in [`VariantStats::max_deviation`] (both converged).
    pub compared: usize,
    /// Solves that hit max_iter.
    pub hits: usize,
    /// Most iterations of a solve.
    pub iters_max: u32,
    /// Mean iterations per solve.
    pub iters_mean: f64,
    /// Largest |u − u_ref|∞ against the preset variant, over solves where both converged.
    pub max_deviation: f64,
    /// Microseconds per solve.
    pub micros_per_solve: f64,
    /// Newton.
    pub newton: bool,
    /// Mean iterations per time step (over states), min and max.
    pub per_step: Vec<(f64, f64, f64)>,
    /// Solves.
    pub solves: usize,
    /// The variant's name.
    pub variant: String,
    /// Warm start.
    pub warm: bool,
}

/// Controls, iterations and time of one variant on (t_k, z_k, p_k) of `count` rollouts of
/// `nt` steps each.
#[allow(clippy::type_complexity)]
fn run_variant<P: TrainingProblem<f64>>(
    problem: &P,
    settings: &FixedPointSettings<f64>,
    v: SolverVariant,
    points: &[(f64, Vec<f64>, Vec<f64>)],
    nt: usize,
) -> Result<(Vec<Vec<f64>>, Vec<u32>, Vec<bool>, f64), Error> {
    let m = problem.control_dim();
    let s = FixedPointSettings {
        step_size: v.alpha,
        ..*settings
    };
    let mut scratch = vec![0.0; scratch_len(m)];
    let mut newton_scratch = vec![0.0; newton::newton_scratch_len(m)];
    let (mut controls, mut iters, mut converged) = (Vec::new(), Vec::new(), Vec::new());
    let mut u = vec![0.0; m];
    // Two identical passes; the faster one's time is reported (less noise from other
    // work on the machine).
    let mut secs = f64::INFINITY;
    for _pass in 0..2 {
        controls.clear();
        iters.clear();
        converged.clear();
        let clock = Instant::now();
        for (i, (t, z, p)) in points.iter().enumerate() {
            if !v.warm || i % nt == 0 {
                u.fill(0.0);
            }
            let err = |e: controller_core::DimensionError| Error::runtime(e.to_string());
            let (term, it) = if v.newton {
                let r = newton::newton_fixed_point_in(
                    problem,
                    *t,
                    z,
                    p,
                    &mut u,
                    &s,
                    &mut newton_scratch,
                )
                .map_err(err)?;
                (r.solve.termination, r.solve.iterations)
            } else {
                let r = fixed_point(problem, *t, z, p, &mut u, &s, &mut scratch).map_err(err)?;
                (r.termination, r.iterations)
            };
            controls.push(u.clone());
            iters.push(it);
            converged.push(term == Termination::Converged);
        }
        secs = secs.min(clock.elapsed().as_secs_f64());
    }
    Ok((controls, iters, converged, secs))
}

/// `--trained` is a directory (issue 25, minor: a file was silently ignored and the
/// study ran on the initial network).
pub(super) fn check_trained(trained: Option<&std::path::Path>) -> Result<(), Error> {
    match trained {
        Some(d) if !d.is_dir() => Err(Error::Usage(format!(
            "--trained {} is not a directory: give the directory of a `host-trainer experiment` run, whose quadrotor/, bicycles5/ and bicycles20/ hold trained runs (runs/jfb-s0/weights.json); omit --trained to study the initial network",
            host_support::guard::quote(&d.to_string_lossy())
        ))),
        _ => Ok(()),
    }
}

/// Runs the fixed-point study into `--out`.
pub fn run(args: &ExperimentArgs) -> Result<(), Error> {
    let problems = if args.smoke {
        vec![ExperimentProblem::Quadrotor, ExperimentProblem::Bicycles(5)]
    } else {
        vec![
            ExperimentProblem::Quadrotor,
            ExperimentProblem::Bicycles(5),
            ExperimentProblem::Bicycles(20),
        ]
    };
    let count = if args.smoke {
        args.fp_states.min(2)
    } else {
        args.fp_states
    };
    let mut md = String::from(
        "# Fixed-point work per control solve\n\nSolves at the states and costates (t_k, z_k, p_k = ∇_zφ(t_k, z_k)) of closed-loop rollouts of the controller (deployed law), from validation states. `warm` starts each solve at the previous step's solution of the same variant; `newton` is the safeguarded projected Newton solve (per-coordinate for the bicycles' diagonal ∂_u g, dense for the quadrotor) that stops by the same residual. Deviation: largest |u − u_ref|∞ against the preset variant (gradient, preset α, u⁰ = 0) over solves where both converged.\n\n",
    );
    let mut problem_solves = Vec::new();
    let mut panels = Vec::new();
    for &problem in &problems {
        // The controller: a trained one if available, else the initial network.
        let config = train_config(args, problem)?;
        let trained = args
            .trained
            .as_ref()
            .map(|d| {
                d.join(problem.key())
                    .join("runs/jfb-s0")
                    .join(crate::metrics::WEIGHTS_FILE)
            })
            .filter(|p| p.exists());
        let (model, shape, params, settings, source) = match &trained {
            Some(path) => {
                let (h, p) = crate::export::load_weights_json(path)
                    .map_err(|e| Error::input(path, e.to_string()))?;
                let model = crate::export::header_problem(&h)
                    .map_err(|e| Error::input(path, e.to_string()))?;
                (model, h.network, p, h.solver, path.display().to_string())
            }
            None => {
                let setup = training::Setup::new(&config)?;
                let p = initial_parameters(setup.shape, 0, config.network.init)?;
                (
                    setup.model,
                    setup.shape,
                    p,
                    setup.fixed_point,
                    "initial network (seed 0)".to_owned(),
                )
            }
        };
        let states = config.problem.sample(count, config.training.val_seed)?;
        let mut ecfg = EngineConfig::new(GradientMode::Implicit, settings);
        ecfg.warm_start = WarmStart::PreviousStep;
        let engine = Engine::new(&model, shape, &params, ecfg)?;
        let n = model.state_dim();
        let nt = model.steps();
        let h = model.horizon() / nt as f64;
        let net = BatchNetwork::new(shape, &params)?;
        let mut ws = NetworkWorkspace::new(shape, nt)?;
        let mut points = Vec::with_capacity(count * nt);
        for x0 in states.iter() {
            let traj = engine.trajectory(x0)?;
            let times: Vec<f64> = (0..nt).map(|k| k as f64 * h).collect();
            let zs = &traj.states[..nt * n];
            let mut grad = vec![0.0; nt * n];
            let mut dt = vec![0.0; nt];
            net.value_gradient(
                &times,
                zs,
                &mut ws,
                GradientOutput {
                    grad_z: &mut grad,
                    time_derivative: &mut dt,
                    value: None,
                },
            )?;
            for k in 0..nt {
                points.push((
                    times[k],
                    zs[k * n..(k + 1) * n].to_vec(),
                    grad[k * n..(k + 1) * n].to_vec(),
                ));
            }
        }
        let preset_alpha = settings.step_size;
        let mut variants = vec![
            SolverVariant {
                alpha: preset_alpha,
                warm: false,
                newton: false,
            },
            SolverVariant {
                alpha: preset_alpha,
                warm: true,
                newton: false,
            },
        ];
        let paper = match problem {
            ExperimentProblem::Bicycles(5) => Some(PAPER_ALPHA_BICYCLES5),
            ExperimentProblem::Bicycles(20) => Some(PAPER_ALPHA_BICYCLES20),
            _ => None,
        };
        if let Some(a) = paper {
            variants.push(SolverVariant {
                alpha: a,
                warm: false,
                newton: false,
            });
            variants.push(SolverVariant {
                alpha: a,
                warm: true,
                newton: false,
            });
        }
        variants.push(SolverVariant {
            alpha: preset_alpha,
            warm: false,
            newton: true,
        });
        variants.push(SolverVariant {
            alpha: preset_alpha,
            warm: true,
            newton: true,
        });
        if !args.quiet {
            eprintln!(
                "fixed-point: {} — {} solves × {} variants ({source})",
                problem.describe(),
                points.len(),
                variants.len()
            );
        }
        let mut stats = Vec::new();
        let mut reference_controls: Vec<Vec<f64>> = Vec::new();
        let mut reference_converged: Vec<bool> = Vec::new();
        for (vi, &v) in variants.iter().enumerate() {
            let (controls, iters, converged, secs) =
                run_variant(&model, &settings, v, &points, nt)?;
            if vi == 0 {
                reference_controls = controls.clone();
                reference_converged = converged.clone();
            }
            let both = || {
                controls
                    .iter()
                    .zip(&reference_controls)
                    .zip(converged.iter().zip(&reference_converged))
                    .filter(|(_, (a, b))| **a && **b)
            };
            let compared = both().count();
            let max_deviation = both()
                .map(|((u, r), _)| {
                    u.iter()
                        .zip(r)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            let per_step: Vec<(f64, f64, f64)> = (0..nt)
                .map(|k| {
                    let s = Spread::of((0..count).map(|b| f64::from(iters[b * nt + k]))).unwrap_or(
                        Spread {
                            mean: f64::NAN,
                            min: f64::NAN,
                            max: f64::NAN,
                        },
                    );
                    (s.mean, s.min, s.max)
                })
                .collect();
            stats.push(VariantStats {
                alpha: v.alpha,
                compared,
                hits: converged.iter().filter(|c| !**c).count(),
                iters_max: iters.iter().copied().max().unwrap_or(0),
                iters_mean: iters.iter().map(|&i| f64::from(i)).sum::<f64>()
                    / iters.len().max(1) as f64,
                max_deviation,
                micros_per_solve: 1e6 * secs / iters.len().max(1) as f64,
                newton: v.newton,
                per_step,
                solves: iters.len(),
                variant: v.name(),
                warm: v.warm,
            });
        }
        md.push_str(&format!(
            "## {}\n\nController: {source}. {} rollouts × {nt} steps = {} solves per variant; tol {:e}, max_iter {}.\n\n| variant | mean iterations | max iterations | not converged (max_iter) | µs per solve | max deviation from the preset solve |\n|---|---|---|---|---|---|\n",
            problem.describe(),
            count,
            points.len(),
            settings.tol,
            settings.max_iter
        ));
        for s in &stats {
            md.push_str(&format!(
                "| {} | {:.1} | {} | {} ({:.1} %) | {:.2} | {} |\n",
                s.variant,
                s.iters_mean,
                s.iters_max,
                s.hits,
                100.0 * s.hits as f64 / s.solves.max(1) as f64,
                s.micros_per_solve,
                if s.compared == 0 {
                    "– (no solve converged)".to_owned()
                } else {
                    format!("{:.1e}", s.max_deviation)
                }
            ));
        }
        md.push('\n');
        panels.push(BandPanel {
            axes: Axes {
                title: format!("{} — iterations per solve", problem.describe()),
                x_label: "time step k".to_owned(),
                y_label: "fixed-point iterations".to_owned(),
                log_x: false,
                log_y: true,
            },
            series: stats
                .iter()
                .map(|s| BandSeries {
                    name: s.variant.clone(),
                    x: (0..nt).map(|k| k as f64).collect(),
                    mean: s.per_step.iter().map(|p| p.0.max(1.0)).collect(),
                    min: s.per_step.iter().map(|p| p.1.max(1.0)).collect(),
                    max: s.per_step.iter().map(|p| p.2.max(1.0)).collect(),
                })
                .collect(),
        });
        problem_solves.push(ProblemSolves {
            controller: source,
            max_iter: settings.max_iter,
            problem: problem.describe(),
            rollouts: count,
            steps: nt,
            tol: settings.tol,
            variants: stats,
        });
    }
    let grid = (1, panels.len());
    plot::band_panels_figure(&panels, grid, &args.out.join("figures/fixed-point.png"))?;
    md.push_str("Figure: `figures/fixed-point.png` (mean over rollouts per time step, band = min–max; iteration counts below 1 are drawn at 1).\n");
    let doc = FixedPointResults {
        experiment: "fixed-point",
        figure: "figures/fixed-point.png",
        machine: machine_description(),
        problems: problem_solves,
        smoke: args.smoke,
    };
    write_results(&args.out, &doc, &md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::report::tests::assert_sorted_keys;

    #[test]
    fn results_serialise_with_sorted_keys() {
        let variant = SolverVariant {
            alpha: 0.1,
            warm: true,
            newton: false,
        };
        assert_eq!(variant.name(), "gradient α=0.1, warm");
        assert_sorted_keys(&FixedPointResults {
            experiment: "fixed-point",
            figure: "figures/fixed-point.png",
            machine: machine_description(),
            problems: vec![ProblemSolves {
                controller: "initial network (seed 0)".to_owned(),
                max_iter: 1000,
                problem: "quadrotor".to_owned(),
                rollouts: 2,
                steps: 20,
                tol: 1e-6,
                variants: vec![VariantStats {
                    alpha: variant.alpha,
                    compared: 40,
                    hits: 0,
                    iters_max: 25,
                    iters_mean: 13.3,
                    max_deviation: 3.4e-4,
                    micros_per_solve: 1.5,
                    newton: variant.newton,
                    per_step: vec![(13.0, 12.0, 14.0), (f64::NAN, f64::NAN, f64::NAN)],
                    solves: 40,
                    variant: variant.name(),
                    warm: variant.warm,
                }],
            }],
            smoke: true,
        });
    }
}
