//! `--problem` and the problem's constants: the flags, and their resolution into a
//! [`ProblemConfig`] (controller-core's defaults for the constants not given).
//!
//! `--problem` names a built-in problem or one that the program registered
//! ([`host_support::problems::register`]); a registered problem takes its constants from
//! a JSON file (`--constants FILE`, every constant given) or its defaults.

use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::Args;
use controller_core::limits;
use controller_core::record::{
    check_constants, Constants, ProblemRecord, RecordError, RecordFault,
};
use host_support::problems::HostProblem;
use host_support::problems::{self, ProblemEntry};

use super::validate::*;
use super::*;

/// The problem and its constants (docs/problems.md). Constants of the other problem are
/// rejected rather than ignored.
#[derive(Args, Debug, Clone)]
#[command(next_help_heading = "Problem")]
pub struct ProblemArgs {
    /// Optimal control problem (docs/problems.md; a program built for a problem of its
    /// own lists it too).
    #[arg(long, value_parser = problem_parser())]
    pub problem: ProblemChoice,

    /// A registered problem's constants: a JSON object that gives every constant by name,
    /// e.g. {"horizon": 3.0, "steps": 60, …} (the names, defaults and domains are in
    /// --help). Without it, the defaults.
    #[arg(long, value_name = "FILE.json")]
    pub constants: Option<PathBuf>,

    /// Number of bicycles N (1 to 1000; bicycles only). State dimension n = 4N. [default: 5]
    #[arg(long, value_name = "N")]
    pub bicycles: Option<usize>,

    /// Time horizon T, in seconds. [default: quadrotor 5, bicycles 4]
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    pub horizon: Option<f64>,

    /// Number of time steps nt of the forward-Euler rollout (step h = T/nt).
    /// [default: quadrotor 250, bicycles 60]
    #[arg(long, value_name = "STEPS")]
    pub nt: Option<usize>,

    /// Terminal-cost weight α_G in G = α_G ‖·‖². [default: quadrotor 1, bicycles 10]
    #[arg(long, value_name = "WEIGHT", allow_negative_numbers = true)]
    pub terminal_weight: Option<f64>,

    /// Standard deviation of the initial-state distribution: quadrotor position and Euler
    /// angles (velocities start at 0) [default: 0.1]; bicycles position, heading and speed
    /// around the circle-swap start [default: 0.05].
    #[arg(long, value_name = "STD", allow_negative_numbers = true)]
    pub init_std: Option<f64>,

    /// Quadrotor mass M (thrust/M is the linear acceleration). [default: 0.5]
    #[arg(
        long,
        value_name = "MASS",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub mass: Option<f64>,

    /// Quadrotor gravitational acceleration g. [default: 1.0]
    #[arg(
        long,
        value_name = "ACCEL",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub gravity: Option<f64>,

    /// Quadrotor running-cost exponent β in L = exp(β‖u‖²); must be > 0. [default: 1.0]
    #[arg(
        long,
        value_name = "BETA",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub beta: Option<f64>,

    /// Quadrotor target state, 12 comma-separated values (x,y,z,ψ,θ,φ,vx,vy,vz,vψ,vθ,vφ).
    /// [default: 2,2,2,0,0,0,0,0,0,0,0,0]
    #[arg(
        long,
        value_name = "Z0,..,Z11",
        value_delimiter = ',',
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub target: Option<Vec<f64>>,

    /// Bicycle wheelbase K (dψ/dt = (v/K) tan δ). [default: 0.5]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub wheelbase: Option<f64>,

    /// Steering bound δ_max in radians, |δ| ≤ δ_max < π/2. [default: 0.5]
    #[arg(
        long,
        value_name = "RAD",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub delta_max: Option<f64>,

    /// Acceleration bound a_max, |a| ≤ a_max. [default: 2.0]
    #[arg(
        long,
        value_name = "ACCEL",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub accel_max: Option<f64>,

    /// Radius R of the circle on which the bicycles start and end. [default: 2.0]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub radius: Option<f64>,

    /// Number of circles K the bicycles are shared out over, each a circle swap of its
    /// own on a square grid (docs/problems.md); 1 puts all N on one circle. [default:
    /// ⌈N/20⌉, so 1 up to 20 bicycles]
    #[arg(long, value_name = "K", help_heading = "Bicycle constants")]
    pub circles: Option<usize>,

    /// Weight q of the reference-tracking term of the running cost. [default: 1.0]
    #[arg(
        long,
        value_name = "WEIGHT",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub tracking_weight: Option<f64>,

    /// Weight α_W of the pairwise collision-avoidance term. [default: 1.0]
    #[arg(
        long,
        value_name = "WEIGHT",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub interaction_weight: Option<f64>,

    /// Length scale r of the collision-avoidance term exp(−d²/(2r²)). [default: 0.25]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub interaction_radius: Option<f64>,
}

/// The value of `--problem`: a built-in problem or a registered one.
#[derive(Clone, Copy, Debug)]
pub enum ProblemChoice {
    /// The quadrotor or the bicycles.
    BuiltIn(ProblemKind),
    /// A problem type the program registered.
    Registered(ProblemEntry),
}

impl PartialEq for ProblemChoice {
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (Self::BuiltIn(a), Self::BuiltIn(b)) => a == b,
            (Self::Registered(a), Self::Registered(b)) => a.id == b.id,
            _ => false,
        }
    }
}

impl From<ProblemKind> for ProblemChoice {
    fn from(kind: ProblemKind) -> Self {
        Self::BuiltIn(kind)
    }
}

/// `--problem`'s parser: the built-in names and those registered when the command line
/// is built (so `--help` lists them).
pub fn problem_parser() -> impl TypedValueParser<Value = ProblemChoice> {
    let mut values = vec![
        PossibleValue::new("quadrotor")
            .help("Quadrotor with exponential running cost (n = 12, m = 4)"),
        PossibleValue::new("bicycles")
            .help("N bicycles swapping places on a circle (n = 4N, m = 2N)"),
    ];
    for e in problems::registered() {
        values.push(PossibleValue::new(e.name).help(format!("registered problem (id {})", e.id)));
    }
    PossibleValuesParser::new(values).try_map(|name: String| match name.as_str() {
        "quadrotor" => Ok(ProblemChoice::BuiltIn(ProblemKind::Quadrotor)),
        "bicycles" => Ok(ProblemChoice::BuiltIn(ProblemKind::Bicycles)),
        // The possible values above were registered; a name that is not (any more) is
        // an error, never another problem.
        other => problems::find(other)
            .map(ProblemChoice::Registered)
            .ok_or_else(|| {
                format!(
                    "no problem {other}; this program knows {}",
                    problems::known_problems()
                )
            }),
    })
}

/// The most bytes a constants file may have (48 constants need a few KiB).
pub const MAX_CONSTANTS_FILE_BYTES: u64 = 1 << 20;

/// The record of a registered problem from a constants file: every constant given,
/// none unknown or twice, each in its domain. The messages name the constant, its
/// domain and default.
pub fn read_constants(path: &Path, entry: &ProblemEntry) -> Result<ProblemRecord, Error> {
    let bytes = host_support::guard::read_limited(path, MAX_CONSTANTS_FILE_BYTES, "constants file")
        .map_err(|e| Error::input(path, e.to_string()))?;
    let text = std::str::from_utf8(&bytes)
        .map_err(|_| Error::input(path, "a constants file is JSON text (UTF-8)"))?;
    let constants: Constants = serde_json::from_str(text).map_err(|e| {
        Error::input(
            path,
            format!(
                "not a constants file: {e}; write a JSON object of numbers, one per constant of {} (see --help)",
                entry.name
            ),
        )
    })?;
    let mut record = entry
        .default_record()
        .map_err(|e| Error::input(path, e.to_string()))?;
    record.constants = constants;
    check_constants(&record, entry.constants).map_err(|e| constant_error(path, entry, e))?;
    record.omit_absent(entry.constants);
    Ok(record)
}

/// A record error of a constants file, with the constant's domain and default.
fn constant_error(path: &Path, entry: &ProblemEntry, e: RecordError) -> Error {
    let RecordError::Constant(c) = e else {
        return Error::input(path, e.to_string());
    };
    let spec = entry.constants.iter().find(|s| c.constant == *s.name);
    let msg = match (c.fault, spec) {
        (RecordFault::Unknown, _) => format!(
            "constant `{}` is not a constant of {}; its constants are {}",
            c.constant,
            entry.name,
            entry.constants.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
        ),
        (RecordFault::Missing, Some(s)) => format!(
            "constant `{}` ({}) is missing: the file must give every constant of {} (its default is {}, its domain [{:e}, {:e}])",
            c.constant, s.doc, entry.name, s.default, s.domain.min, s.domain.max
        ),
        (_, Some(s)) => format!("{c}; {} (default {})", s.doc, s.default),
        (_, None) => c.to_string(),
    };
    Error::input(path, msg)
}

/// The constants of a registered problem for `--help`: name, default, domain, meaning.
pub fn constants_help(entry: &ProblemEntry) -> String {
    let mut s = format!(
        "Constants of {} (id {}), for --constants FILE.json (every one given):\n",
        entry.name, entry.id
    );
    for c in entry.constants {
        s.push_str(&format!(
            "  {:<24} default {:<10} domain [{:e}, {:e}]{}  {}\n",
            c.name,
            c.default,
            c.domain.min,
            c.domain.max,
            if c.kind == controller_core::record::ConstantKind::Count {
                ", whole"
            } else {
                ""
            },
            c.doc
        ));
    }
    s
}

impl ProblemArgs {
    /// The built-in problem chosen, if it is one.
    fn kind(&self) -> Option<ProblemKind> {
        match self.problem {
            ProblemChoice::BuiltIn(k) => Some(k),
            ProblemChoice::Registered(_) => None,
        }
    }

    /// Number of bicycles (validated), or `None` for the quadrotor.
    fn bicycle_count(&self) -> Result<Option<usize>, Error> {
        match self.kind() {
            None | Some(ProblemKind::Quadrotor) => Ok(None),
            Some(ProblemKind::Bicycles) => {
                let n = self.bicycles.unwrap_or(BIKE_DEFAULT_COUNT);
                if (1..=BIKE_MAX_COUNT).contains(&n) {
                    Ok(Some(n))
                } else {
                    Err(invalid(
                        "bicycles",
                        n,
                        &format!("the number of bicycles must be between 1 and {BIKE_MAX_COUNT}"),
                        "the paper uses 5 and 20",
                    ))
                }
            }
        }
    }

    /// A registered problem: the constants file or the defaults; the built-in problems'
    /// constant flags are refused (they are not this problem's).
    fn resolve_registered(&self, entry: &ProblemEntry) -> Result<ProblemConfig, Error> {
        reject_foreign(
            entry.name,
            &[
                ("bicycles", self.bicycles.is_some()),
                ("horizon", self.horizon.is_some()),
                ("nt", self.nt.is_some()),
                ("terminal-weight", self.terminal_weight.is_some()),
                ("init-std", self.init_std.is_some()),
                ("mass", self.mass.is_some()),
                ("gravity", self.gravity.is_some()),
                ("beta", self.beta.is_some()),
                ("target", self.target.is_some()),
                ("wheelbase", self.wheelbase.is_some()),
                ("delta-max", self.delta_max.is_some()),
                ("accel-max", self.accel_max.is_some()),
                ("radius", self.radius.is_some()),
                ("circles", self.circles.is_some()),
                ("tracking-weight", self.tracking_weight.is_some()),
                ("interaction-weight", self.interaction_weight.is_some()),
                ("interaction-radius", self.interaction_radius.is_some()),
            ],
        )
        .map_err(|e| match e {
            Error::Usage(m) => Error::Usage(format!(
                "{m}; {}'s constants come from --constants FILE.json",
                entry.name
            )),
            e => e,
        })?;
        let record = match &self.constants {
            Some(path) => read_constants(path, entry)?,
            None => entry.default_record().map_err(|e| {
                Error::Usage(format!(
                    "the defaults of problem {} are not valid: {e}",
                    entry.name
                ))
            })?,
        };
        let config = ProblemConfig::from_record(&record).map_err(|e| match &self.constants {
            Some(path) => constant_error(path, entry, e),
            None => Error::Usage(format!(
                "the defaults of problem {} are not usable: {e}",
                entry.name
            )),
        })?;
        checked_problem(config)
    }

    /// The problem instance: the flags given, docs/problems.md's constants for the rest.
    pub fn resolve(&self) -> Result<ProblemConfig, Error> {
        let kind = match self.problem {
            ProblemChoice::Registered(entry) => return self.resolve_registered(&entry),
            ProblemChoice::BuiltIn(kind) => kind,
        };
        if self.constants.is_some() {
            return Err(Error::Usage(format!(
                "--constants is for a registered problem's constants; the {}'s have their own flags (see --help)",
                match kind {
                    ProblemKind::Quadrotor => "quadrotor",
                    ProblemKind::Bicycles => "bicycles",
                }
            )));
        }
        let horizon = self
            .horizon
            .map(|v| within("horizon", &limits::HORIZON, v))
            .transpose()?;
        let nt = self
            .nt
            .map(|v| count_within("nt", &limits::STEPS, v))
            .transpose()?;
        let terminal_weight = self
            .terminal_weight
            .map(|v| non_negative("terminal-weight", "the terminal weight", v))
            .transpose()?;
        let init_std = self
            .init_std
            .map(|v| non_negative("init-std", "the initial standard deviation", v))
            .transpose()?;
        match kind {
            ProblemKind::Quadrotor => {
                reject_foreign(
                    "quadrotor",
                    &[
                        ("bicycles", self.bicycles.is_some()),
                        ("wheelbase", self.wheelbase.is_some()),
                        ("delta-max", self.delta_max.is_some()),
                        ("accel-max", self.accel_max.is_some()),
                        ("radius", self.radius.is_some()),
                        ("circles", self.circles.is_some()),
                        ("tracking-weight", self.tracking_weight.is_some()),
                        ("interaction-weight", self.interaction_weight.is_some()),
                        ("interaction-radius", self.interaction_radius.is_some()),
                    ],
                )?;
                let ProblemConfig::Quadrotor(mut q) = ProblemConfig::default_quadrotor() else {
                    unreachable!("default_quadrotor returns a quadrotor")
                };
                if let Some(v) = self.mass {
                    q.mass = within("mass", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.gravity {
                    q.gravity = finite("gravity", "the gravity g", v)?;
                    within("gravity", &limits::CONSTANT, v.abs())?;
                }
                if let Some(v) = self.beta {
                    q.beta = positive(
                        "beta",
                        "the cost exponent β (needed for a unique maximiser)",
                        v,
                    )?;
                    within("beta", &limits::BETA, v)?;
                }
                if let Some(t) = &self.target {
                    if t.len() != controller_core::models::QUADROTOR_STATE_DIM {
                        return Err(Error::Usage(format!(
                            "--target has {} values but the quadrotor state has 12; give 12 comma-separated numbers, e.g. --target 2,2,2,0,0,0,0,0,0,0,0,0",
                            t.len()
                        )));
                    }
                    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
                        return Err(Error::Usage(format!(
                            "--target value {} (z{i}) is not a finite number; give 12 finite comma-separated numbers",
                            t[i]
                        )));
                    }
                    q.target = t.clone();
                }
                if let Some(v) = terminal_weight {
                    q.terminal_weight = v;
                }
                if let Some(v) = init_std {
                    q.init_std = v;
                }
                if let Some(v) = horizon {
                    q.horizon = v;
                }
                if let Some(v) = nt {
                    q.nt = v;
                }
                checked_problem(ProblemConfig::Quadrotor(q))
            }
            ProblemKind::Bicycles => {
                reject_foreign(
                    "bicycles",
                    &[
                        ("mass", self.mass.is_some()),
                        ("gravity", self.gravity.is_some()),
                        ("beta", self.beta.is_some()),
                        ("target", self.target.is_some()),
                    ],
                )?;
                let count = self.bicycle_count()?.unwrap_or(BIKE_DEFAULT_COUNT);
                let ProblemConfig::Bicycles(mut b) = ProblemConfig::default_bicycles(count) else {
                    unreachable!("default_bicycles returns bicycles")
                };
                if let Some(v) = self.wheelbase {
                    b.wheelbase = within("wheelbase", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.delta_max {
                    if !(v.is_finite() && v > 0.0 && v < FRAC_PI_2 && limits::STEER_MAX.contains(v))
                    {
                        return Err(invalid(
                            "delta-max",
                            v,
                            "the steering bound must lie in (0, 1.5] rad (tan δ has a pole at π/2 ≈ 1.5708)",
                            &omit_hint("delta-max"),
                        ));
                    }
                    b.delta_max = v;
                }
                if let Some(v) = self.accel_max {
                    b.accel_max = within("accel-max", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.radius {
                    b.radius = within("radius", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.circles {
                    b.circles = within("circles", &limits::CIRCLES, v as f64)? as usize;
                }
                if let Some(v) = self.tracking_weight {
                    b.tracking_weight =
                        non_negative("tracking-weight", "the tracking weight q", v)?;
                }
                if let Some(v) = self.interaction_weight {
                    b.interaction_weight =
                        non_negative("interaction-weight", "the interaction weight α_W", v)?;
                }
                if let Some(v) = self.interaction_radius {
                    b.interaction_radius =
                        within("interaction-radius", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = terminal_weight {
                    b.terminal_weight = v;
                }
                if let Some(v) = init_std {
                    b.init_std = v;
                }
                if let Some(v) = horizon {
                    b.horizon = v;
                }
                if let Some(v) = nt {
                    b.nt = v;
                }
                // K > N leaves circles empty, the layout spread for bicycles that are not
                // there (the limit's reason says so; nothing checked it).
                if b.circles > b.count {
                    return Err(Error::Usage(format!(
                        "--circles {} is more than the {} bicycles: at most one circle per bicycle; omit --circles for ⌈N/20⌉",
                        b.circles, b.count
                    )));
                }
                checked_problem(ProblemConfig::Bicycles(b))
            }
        }
    }
}

/// The resolved problem against controller-core's limits (the ones the blob decoder
/// applies, so that a run's blob always loads): catches what no single flag check does.
fn checked_problem(problem: ProblemConfig) -> Result<ProblemConfig, Error> {
    let checked = match problem.to_model() {
        HostProblem::BuiltIn(m) => controller_core::blob::validate_model(&m)
            .and_then(|()| controller_core::blob::validate_model(&m.cast::<f32>())),
        registered => registered
            .record()
            .and_then(|_| registered.cast::<f32>())
            .map(drop)
            .map_err(Into::into),
    };
    checked.map_err(|e| {
            Error::Usage(format!(
                "the problem's constants are outside the limits a controller blob accepts: {e}; change the flag that sets it"
            ))
        })?;
    Ok(problem)
}
