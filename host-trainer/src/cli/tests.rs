//! The command line's resolution and messages.
use super::*;
use crate::optim::Schedule;
use clap::CommandFactory;
use host_support::states::validation_seed;

fn train(args: &str) -> Result<TrainConfig, Error> {
    let argv = format!("host-trainer train {args} --out /tmp/x");
    let cli =
        Cli::try_parse_from(argv.split_whitespace()).map_err(|e| Error::usage(e.to_string()))?;
    match cli.command {
        Command::Train(a) => a.resolve(),
        _ => unreachable!(),
    }
}

#[test]
fn train_without_flags_is_the_librarys_preset() {
    for (flags, problem) in [
        ("--problem quadrotor", ProblemConfig::default_quadrotor()),
        ("--problem bicycles", ProblemConfig::default_bicycles(5)),
        (
            "--problem bicycles --bicycles 20",
            ProblemConfig::default_bicycles(20),
        ),
        (
            "--problem bicycles --bicycles 100",
            ProblemConfig::default_bicycles(100),
        ),
    ] {
        assert_eq!(
            train(flags).unwrap(),
            TrainConfig::preset(problem),
            "{flags}"
        );
    }
    assert_eq!(
        train("--problem bicycles --mode jfb-k --epochs 40 --seed 3").unwrap(),
        TrainConfig::preset(ProblemConfig::default_bicycles(5))
            .with_mode(GradMode::JfbK)
            .with_epochs(40)
            .with_seed(3)
    );
}

fn usage_msg(args: &str) -> String {
    match train(args) {
        Err(Error::Usage(m)) => m,
        other => panic!("expected a usage error for `{args}`, got {other:?}"),
    }
}

#[test]
fn clap_definition_is_consistent() {
    Cli::command().debug_assert();
}

#[test]
fn quadrotor_preset() {
    let c = train("--problem quadrotor").unwrap();
    assert_eq!(c.training.epochs, 600);
    assert_eq!(c.training.lr, 1e-3);
    assert_eq!(c.training.batch, 50);
    assert_eq!(c.training.scheduler, SchedulerConfig::Constant);
    assert_eq!(c.problem.nt(), 250);
    assert_eq!(c.problem.horizon(), 5.0);
    assert_eq!(
        c.solver,
        SolverConfig {
            alpha: 0.1,
            tol: 1e-3,
            max_iter: 500,
            method: Method::Gradient,
        }
    );
    assert_eq!(
        c.network,
        NetworkConfig {
            width: 128,
            depth: 4,
            rank: 10,
            init: InitConfig::PAPER,
            time_scale: 1.0,
            shared: false,
        }
    );
    assert_eq!(c.gradient.mode, GradMode::Jfb);
    assert_eq!(c.gradient.unroll_k, None);
    assert_eq!(c.training.val_size, 500);
    assert_eq!(c.training.val_seed, validation_seed(0));
    assert_eq!(c.training.checkpoint_every, 10);
    assert_eq!(c.problem, ProblemConfig::default_quadrotor());
}

#[test]
fn bicycle_presets() {
    let c = train("--problem bicycles").unwrap();
    assert_eq!(c.problem.state_dim(), 20);
    assert_eq!(c.problem.control_dim(), 10);
    // The project's recipe (docs/RESULTS.md, section 8), not the paper's.
    assert_eq!(
        (c.training.epochs, c.training.lr, c.training.batch),
        (BICYCLES_EPOCHS, 3e-3, 200)
    );
    assert_eq!(
        c.training.scheduler,
        SchedulerConfig::Cosine {
            min_lr: 1e-5,
            period: BICYCLES_EPOCHS,
            restart_mult: None
        }
    );
    // One fixed set of 200 states for 5 bicycles (RESULTS 8.6, row fixed200).
    assert!(!c.training.resample);
    assert_eq!(c.gradient.mode, GradMode::JfbDiag);
    assert_eq!((c.problem.horizon(), c.problem.nt()), (4.0, 60));
    assert_eq!(
        c.solver,
        SolverConfig {
            alpha: 0.1,
            tol: 1e-4,
            max_iter: 1000,
            method: Method::Newton,
        }
    );
    // The paper's recipe is a few flags away.
    let paper = train(
        "--problem bicycles --epochs 150 --scheduler plateau --batch 300 --mode jfb --solver gradient",
    )
    .unwrap();
    assert_eq!(paper.training.scheduler, SchedulerConfig::plateau_default());
    assert!(!paper.training.resample);
    assert_eq!(paper.training.batch, 300);

    let c = train("--problem bicycles --bicycles 20").unwrap();
    assert_eq!(
        (c.training.epochs, c.training.lr, c.training.batch),
        (BICYCLES20_EPOCHS, 5e-3, 200)
    );
    assert!(
        c.training.resample,
        "20 bicycles draw fresh states every epoch"
    );
    assert_eq!(c.problem.state_dim(), 80);
    assert_eq!(c.network.rank, 10);

    let c = train("--problem bicycles --bicycles 7").unwrap();
    assert_eq!(
        (c.training.epochs, c.training.lr, c.training.batch),
        (BICYCLES_EPOCHS, 3e-3, 200)
    );
    assert!(!c.training.resample);

    // Bounded controls start from a small value gradient; the flags override it.
    assert_eq!(c.network.init, InitConfig::SMALL_GRADIENT);
    let c = train("--problem bicycles --init-w 1 --init-a-scale 1").unwrap();
    assert_eq!(c.network.init, InitConfig::PAPER);

    // Small problems cap the default rank at n + 1.
    let c = train("--problem bicycles --bicycles 1").unwrap();
    assert_eq!(c.network.rank, 5);
}

#[test]
fn bicycles_on_circles_of_20_share_one_network_over_the_circles() {
    // The 20-bicycle recipe per circle: 200 circles of fresh states per epoch.
    for (n, batch) in [(100, 40), (1000, 4), (40, 100)] {
        let c = train(&format!("--problem bicycles --bicycles {n}")).unwrap();
        assert!(c.network.shared, "{n} bicycles");
        assert_eq!(
            (c.training.epochs, c.training.lr, c.training.batch),
            (BICYCLES20_EPOCHS, 5e-3, batch),
            "{n} bicycles"
        );
        assert!(c.training.resample);
        assert_eq!(c.training.val_every, crate::config::SHARED_VAL_EVERY);
        let setup = crate::training::Setup::new(&c).unwrap();
        assert_eq!(
            setup.shape.input_dim, 81,
            "{n} bicycles: one circle's 80 states"
        );
        let whole = train(&format!(
            "--problem bicycles --bicycles {n} --value-network whole"
        ))
        .unwrap();
        assert!(!whole.network.shared);
        assert_eq!(
            crate::training::Setup::new(&whole).unwrap().shape.input_dim,
            4 * n + 1
        );
    }
    // Uneven circles (50: 17, 17, 16), one circle, and 20 or fewer: one network over the
    // whole state, and the flag that asks for sharing is refused (cli tests above).
    for flags in [
        "--bicycles 50",
        "--bicycles 100 --circles 1",
        "--bicycles 20",
        "--bicycles 5",
    ] {
        let c = train(&format!("--problem bicycles {flags}")).unwrap();
        assert!(!c.network.shared, "{flags}");
    }
    let c = train("--problem bicycles --bicycles 50").unwrap();
    assert_eq!(
        (c.training.epochs, c.training.batch),
        (BICYCLES_EPOCHS, 200)
    );
}

#[test]
fn flags_override_presets() {
    let c = train(
        "--problem quadrotor --epochs 3 --lr 0.01 --batch 8 --seed 9 --val-seed 4 --width 16 --depth 3 --rank 2 \
         --alpha 0.05 --tol 1e-6 --max-iter 50 --nt 20 --horizon 1.5 --mode unrolled --unroll-k 7 \
         --scheduler plateau --plateau-patience 3 --mass 1.5 --gravity -9.81 --target 1,0,0,0,0,0,0,0,0,0,0,-1",
    )
    .unwrap();
    assert_eq!(c.training.epochs, 3);
    assert_eq!(c.training.seed, 9);
    assert_eq!(c.training.val_seed, 4);
    assert_eq!(
        c.network,
        NetworkConfig {
            width: 16,
            depth: 3,
            rank: 2,
            init: InitConfig::PAPER,
            time_scale: 1.0,
            shared: false,
        }
    );
    assert_eq!(c.gradient.unroll_k, Some(7));
    assert_eq!(
        c.training.scheduler,
        SchedulerConfig::Plateau {
            factor: 0.5,
            patience: 3,
            min_lr: 1e-8
        }
    );
    match &c.problem {
        ProblemConfig::Quadrotor(q) => {
            assert_eq!(q.mass, 1.5);
            assert_eq!(q.gravity, -9.81);
            assert_eq!(q.target[11], -1.0);
            assert_eq!((q.horizon, q.nt), (1.5, 20));
        }
        _ => panic!(),
    }
    assert_eq!(c.problem.step(), 1.5 / 20.0);
}

#[test]
fn unrolled_mode_gets_a_default_k() {
    let c = train("--problem quadrotor --mode unrolled").unwrap();
    assert_eq!(c.gradient.unroll_k, Some(DEFAULT_UNROLL_K));
}

#[test]
fn invalid_numbers_are_named() {
    let m = usage_msg("--problem quadrotor --epochs 0");
    assert!(m.contains("--epochs 0") && m.contains("at least 1"), "{m}");
    let m = usage_msg("--problem quadrotor --alpha -1");
    assert!(
        m.contains("--alpha -1") && m.contains("greater than 0"),
        "{m}"
    );
    let m = usage_msg("--problem quadrotor --tol nan");
    assert!(m.contains("--tol NaN"), "{m}");
    let m = usage_msg("--problem quadrotor --lr inf");
    assert!(m.contains("--lr inf"), "{m}");
    let m = usage_msg("--problem quadrotor --depth 1");
    assert!(m.contains("--depth 1"), "{m}");
    let m = usage_msg("--problem bicycles --init-a-scale 0");
    assert!(
        m.contains("--init-a-scale 0") && m.contains("greater than 0"),
        "{m}"
    );
    let m = usage_msg("--problem bicycles --init-w nan");
    assert!(m.contains("--init-w NaN") && m.contains("finite"), "{m}");
    let m = usage_msg("--problem quadrotor --rank 14");
    assert!(m.contains("n + 1 = 13"), "{m}");
    let m = usage_msg("--problem bicycles --bicycles 100 --value-network shared --rank 82");
    assert!(m.contains("n/K + 1 = 81"), "{m}");
    // Sharing needs blocks: not the quadrotor, not one circle, not unequal circles.
    for flags in [
        "--problem quadrotor --value-network shared",
        "--problem bicycles --bicycles 100 --circles 1 --value-network shared",
        "--problem bicycles --bicycles 50 --value-network shared",
    ] {
        let m = usage_msg(flags);
        assert!(
            m.contains("--value-network shared") && m.contains("blocks"),
            "{m}"
        );
    }
    let m = usage_msg("--problem bicycles --bicycles 1001");
    assert!(m.contains("between 1 and 1000"), "{m}");
    let m = usage_msg("--problem bicycles --bicycles 0");
    assert!(m.contains("--bicycles 0"), "{m}");
    let m = usage_msg("--problem bicycles --delta-max 1.6");
    assert!(m.contains("π/2"), "{m}");
    let m = usage_msg("--problem bicycles --scheduler plateau --plateau-factor 1");
    assert!(m.contains("strictly between 0 and 1"), "{m}");
    let m = usage_msg("--problem quadrotor --target 1,2,3");
    assert!(m.contains("3 values") && m.contains("12"), "{m}");
    let m = usage_msg("--problem bicycles --init-std -0.1");
    assert!(m.contains("--init-std -0.1"), "{m}");
}

#[test]
fn circles_default_to_one_per_twenty_bicycles_and_can_be_set() {
    let circles = |flags: &str| match train(flags).unwrap().problem {
        ProblemConfig::Bicycles(b) => b.circles,
        other => panic!("{other:?}"),
    };
    assert_eq!(circles("--problem bicycles --bicycles 20"), 1);
    assert_eq!(circles("--problem bicycles --bicycles 21"), 2);
    assert_eq!(circles("--problem bicycles --bicycles 1000"), 50);
    assert_eq!(circles("--problem bicycles --bicycles 100 --circles 1"), 1);
    let m = usage_msg("--problem bicycles --circles 0");
    assert!(m.contains("--circles 0") && m.contains("circles"), "{m}");
    let m = usage_msg("--problem quadrotor --circles 2");
    assert!(m.contains("--circles does not apply"), "{m}");
}

#[test]
fn flags_of_the_other_problem_are_rejected() {
    let m = usage_msg("--problem quadrotor --bicycles 5 --radius 3");
    assert!(
        m.contains("--bicycles, --radius do not apply to --problem quadrotor"),
        "{m}"
    );
    let m = usage_msg("--problem bicycles --mass 1");
    assert!(
        m.contains("--mass does not apply to --problem bicycles"),
        "{m}"
    );
}

#[test]
fn inconsistent_schedule_and_mode_flags_are_rejected() {
    let m = usage_msg("--problem quadrotor --plateau-patience 3");
    assert!(
        m.contains("--scheduler plateau") && m.contains("preset"),
        "{m}"
    );
    let m = usage_msg("--problem bicycles --scheduler constant --min-lr 1e-6");
    assert!(m.contains("--min-lr"), "{m}");
    let m = usage_msg("--problem quadrotor --unroll-k 5");
    assert!(m.contains("--mode unrolled"), "{m}");
}

#[test]
fn penalties_and_damping_are_validated_and_recorded() {
    let c = train("--problem bicycles --hjb-penalty 0.5 --terminal-penalty 2").unwrap();
    assert_eq!(
        (c.gradient.hjb_penalty, c.gradient.terminal_penalty),
        (0.5, 2.0)
    );
    assert_eq!(c.gradient.damping, 0.0);
    let c = train("--problem bicycles --mode implicit --damping 0.25").unwrap();
    assert_eq!(c.gradient.damping, 0.25);
    assert!(usage_msg("--problem bicycles --hjb-penalty -1").contains("--hjb-penalty"));
    assert!(usage_msg("--problem bicycles --terminal-penalty nan").contains("--terminal-penalty"));
    assert!(usage_msg("--problem bicycles --damping 1").contains("--mode implicit"));
    assert!(usage_msg("--problem bicycles --mode implicit --damping -1").contains("--damping"));
    // Run files from before these settings read as none.
    let json = serde_json::to_string(&train("--problem quadrotor").unwrap()).unwrap();
    let old = json
        .replace(",\"damping\":0.0", "")
        .replace(",\"hjb_penalty\":0.0", "")
        .replace(",\"terminal_penalty\":0.0", "");
    assert!(
        !old.contains("penalty") && !old.contains("damping"),
        "{old}"
    );
    let back: TrainConfig = serde_json::from_str(&old).unwrap();
    assert_eq!(
        back.gradient.penalties(),
        crate::engine::Penalties::default()
    );
}

#[test]
fn precision_is_recorded_and_older_run_files_read_as_f64() {
    use crate::network::Precision;
    // Every preset trains with f32 products and f32 activations (f32-act); --precision
    // f64 is the verified path.
    for problem in ["quadrotor", "bicycles", "bicycles --bicycles 20"] {
        let c = train(&format!("--problem {problem}")).unwrap();
        assert_eq!(c.gradient.precision, Precision::F32Act, "{problem}");
    }
    // A registered problem's default keeps f64 activations (they are measured on the
    // built-in problems only).
    assert_eq!(
        crate::config::registered_default().precision,
        Precision::F32
    );
    let c = train("--problem bicycles --precision f64").unwrap();
    assert_eq!(c.gradient.precision, Precision::F64);
    let json = serde_json::to_string(&c).unwrap();
    assert!(json.contains("\"precision\":\"f64\""), "{json}");
    assert!(train("--problem bicycles --precision f16").is_err());
    let old = json.replace(",\"precision\":\"f64\"", "");
    assert!(!old.contains("precision"), "{old}");
    let back: TrainConfig = serde_json::from_str(&old).unwrap();
    assert_eq!(back.gradient.precision, Precision::F64);
}

#[test]
fn config_round_trips_through_json() {
    let c = train("--problem bicycles --bicycles 3 --mode unrolled").unwrap();
    let json = serde_json::to_string(&c).unwrap();
    assert!(json.contains("\"kind\":\"bicycles\""), "{json}");
    assert!(json.contains("\"mode\":\"unrolled\""), "{json}");
    let back: TrainConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, c);
}

#[test]
fn schedules_are_built_from_the_config() {
    let c =
        train("--problem bicycles --scheduler plateau --plateau-factor 0.25 --plateau-patience 2")
            .unwrap();
    match c.schedule() {
        Schedule::Plateau(p) => {
            assert_eq!((p.factor, p.patience, p.min_lr), (0.25, 2, 1e-8));
            assert_eq!(p.threshold, 1e-4);
            assert_eq!(p.cooldown, 0);
        }
        other => panic!("expected plateau, got {other:?}"),
    }
    assert_eq!(c.adam(3).lr, 3e-3);

    // Cosine: one cycle over the run, from --lr to --min-lr.
    let c =
        train("--problem quadrotor --scheduler cosine --epochs 40 --lr 0.5 --min-lr 0.1").unwrap();
    match c.schedule() {
        Schedule::Cosine(s) => {
            assert_eq!((s.base_lr, s.min_lr, s.period), (0.5, 0.1, 40));
            assert_eq!(s.restart_mult, None);
        }
        other => panic!("expected cosine, got {other:?}"),
    }
    // Warm restarts: by default three cycles T + 2T + 4T fill the run.
    let c = train("--problem quadrotor --scheduler warm-restarts --epochs 700").unwrap();
    match c.schedule() {
        Schedule::Cosine(s) => assert_eq!((s.period, s.restart_mult), (100, Some(2))),
        other => panic!("expected warm restarts, got {other:?}"),
    }
    let c =
        train("--problem quadrotor --scheduler warm-restarts --restart-period 7 --restart-mult 3")
            .unwrap();
    match c.schedule() {
        Schedule::Cosine(s) => assert_eq!((s.period, s.restart_mult), (7, Some(3))),
        other => panic!("expected warm restarts, got {other:?}"),
    }
    // A flag of another schedule is named in the error.
    let msg = usage_msg("--problem quadrotor --scheduler cosine --restart-period 5");
    assert!(
        msg.contains("--restart-period") && msg.contains("cosine"),
        "{msg}"
    );
    let msg = usage_msg("--problem quadrotor --plateau-patience 5");
    assert!(
        msg.contains("--plateau-patience") && msg.contains("constant"),
        "{msg}"
    );
    assert!(
        usage_msg("--problem quadrotor --scheduler warm-restarts --restart-mult 0")
            .contains("--restart-mult")
    );
}

#[test]
fn resample_is_a_recorded_choice() {
    assert!(!train("--problem quadrotor").unwrap().training.resample);
    assert!(
        train("--problem quadrotor --resample")
            .unwrap()
            .training
            .resample
    );
    assert!(
        !train("--problem bicycles --bicycles 20 --resample false")
            .unwrap()
            .training
            .resample
    );
    assert!(
        train("--problem bicycles --resample")
            .unwrap()
            .training
            .resample
    );
    // Run files written before the flag existed used the fixed set.
    let c = train("--problem quadrotor --resample").unwrap();
    let mut v = serde_json::to_value(&c).unwrap();
    v["training"].as_object_mut().unwrap().remove("resample");
    let old: TrainConfig = serde_json::from_value(v).unwrap();
    assert!(!old.training.resample);
}

#[test]
fn solver_overrides_keep_unset_values() {
    let args = SolverArgs {
        alpha: None,
        tol: Some(1e-9),
        max_iter: None,
        solver: Some(SolverMethod::Newton),
    };
    let base = SolverConfig {
        alpha: 0.1,
        tol: 1e-3,
        max_iter: 500,
        method: Method::Gradient,
    };
    assert_eq!(
        args.resolve(&base).unwrap(),
        SolverConfig {
            alpha: 0.1,
            tol: 1e-9,
            max_iter: 500,
            method: Method::Newton,
        }
    );
    let bad = SolverArgs {
        alpha: Some(0.0),
        tol: None,
        max_iter: None,
        solver: None,
    };
    assert!(bad.overrides().is_err());
}

#[test]
fn help_and_version_succeed_and_parse_errors_are_usage_errors() {
    assert!(matches!(
        parse_from(["host-trainer", "--version"]),
        Ok(None)
    ));
    match parse_from(["host-trainer", "train", "--problem", "plane", "--out", "x"]) {
        Err(Error::Usage(m)) => {
            assert!(m.contains("invalid value 'plane'"), "{m}");
            assert!(!m.starts_with("error:"), "{m}");
        }
        other => panic!("{other:?}"),
    }
    match parse_from(["host-trainer", "train", "--problem", "quadrotor"]) {
        Err(Error::Usage(m)) => assert!(m.contains("--out"), "{m}"),
        other => panic!("{other:?}"),
    }
}

/// Issue 25 (minor): the `--tol` messages contradicted each other about 0 ("greater
/// than 0" for 0 and −1, "between 0 and 1 (tol = 0 is allowed …)" for 1e9). Every
/// refused value now gets the one requirement.
#[test]
fn item_minor_tol_messages_agree() {
    let messages: Vec<String> = ["0", "-1", "1e9", "nan", "inf"]
        .iter()
        .map(|v| match train(&format!("--problem quadrotor --tol {v}")) {
            Err(Error::Usage(m)) => m,
            other => panic!("--tol {v}: {other:?}"),
        })
        .collect();
    for m in &messages {
        assert!(m.contains("greater than 0 and at most 1"), "{m}");
        assert!(!m.contains("is allowed"), "{m}");
    }
    assert!(train("--problem quadrotor --tol 1").is_ok());
    assert!(train("--problem quadrotor --tol 1e-12").is_ok());
}

/// `--starts K` without `--start-epochs` gives each candidate a quarter of the run, and
/// at least one epoch; one start is no multi-start at all.
#[test]
fn the_starts_default_to_a_quarter_of_the_run() {
    use crate::config::StartsConfig;
    let c = train("--problem quadrotor --epochs 100 --starts 3").unwrap();
    assert_eq!(
        c.training.starts,
        Some(StartsConfig {
            count: 3,
            epochs: 25
        })
    );
    // A run shorter than 4 epochs: candidates of 1 epoch, not a refused --start-epochs 0.
    let c = train("--problem quadrotor --epochs 3 --starts 2").unwrap();
    assert_eq!(c.training.starts.map(|s| s.epochs), Some(1));
    let c = train("--problem quadrotor --starts 1").unwrap();
    assert_eq!(c.training.starts, None);
}
