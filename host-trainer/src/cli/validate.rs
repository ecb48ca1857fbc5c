//! Checks of single flag values, with messages that name the flag, show the value,
//! state the requirement and say what to do.

use crate::error::Error;

/// The largest penalty weight: the penalties are squared residuals of the problem's
/// scale, and a weight beyond 1e6 only overflows the loss (issue 25 item 12:
/// `--hjb-penalty 1e308` reported "training diverged" with a finite loss).
pub(super) const MAX_PENALTY_WEIGHT: f64 = 1e6;

/// A penalty weight: finite, non-negative and at most [`MAX_PENALTY_WEIGHT`].
pub(super) fn penalty_weight(flag: &str, value: f64) -> Result<f64, Error> {
    if value.is_finite() && (0.0..=MAX_PENALTY_WEIGHT).contains(&value) {
        Ok(value)
    } else {
        Err(invalid(
            flag,
            value,
            &format!("a penalty weight must be a number between 0 and {MAX_PENALTY_WEIGHT:e} (beyond it the penalty overflows the loss)"),
            "use 0 to turn the penalty off",
        ))
    }
}

/// "--flag VALUE is not valid: REQUIREMENT; HINT".
pub(super) fn invalid(
    flag: &str,
    value: impl std::fmt::Display,
    requirement: &str,
    hint: &str,
) -> Error {
    let value = shown_value(&value.to_string());
    Error::Usage(format!(
        "--{flag} {value} is not valid: {requirement}; {hint}"
    ))
}

/// A flag's value as a message shows it: a long number in scientific notation (`--lr
/// 1e308` printed 309 digits), other long text quoted to at most
/// [`host_support::guard::QUOTE_MAX`] characters.
pub(super) fn shown_value(text: &str) -> String {
    const LONG: usize = 24;
    match text.parse::<f64>() {
        Ok(v) if text.len() > LONG => format!("{v:e}"),
        _ if text.chars().count() > LONG || text.chars().any(char::is_control) => {
            host_support::guard::quote(text)
        }
        _ => text.to_owned(),
    }
}

pub(super) fn omit_hint(flag: &str) -> String {
    format!("omit --{flag} to use the default")
}

/// A finite number > 0.
pub(super) fn positive(flag: &str, what: &str, v: f64) -> Result<f64, Error> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number greater than 0"),
            &omit_hint(flag),
        ))
    }
}

/// A finite number ≥ 0.
pub(super) fn non_negative(flag: &str, what: &str, v: f64) -> Result<f64, Error> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number ≥ 0"),
            &omit_hint(flag),
        ))
    }
}

/// Any finite number.
pub(super) fn finite(flag: &str, what: &str, v: f64) -> Result<f64, Error> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number"),
            &omit_hint(flag),
        ))
    }
}

/// An integer ≥ `min`.
pub(super) fn at_least<T: PartialOrd + std::fmt::Display + Copy>(
    flag: &str,
    what: &str,
    v: T,
    min: T,
) -> Result<T, Error> {
    if v >= min {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be at least {min}"),
            &omit_hint(flag),
        ))
    }
}

/// A value inside one of controller-core's [`limits`](controller_core::limits) (the same
/// ranges the blob decoder applies), with the limit's reason in the message.
pub(super) fn within(
    flag: &str,
    limit: &controller_core::limits::Limit,
    v: f64,
) -> Result<f64, Error> {
    limit.check(v).map_err(|_| {
        invalid(
            flag,
            v,
            &format!(
                "{} must be between {} and {} ({})",
                limit.what, limit.min, limit.max, limit.reason
            ),
            &omit_hint(flag),
        )
    })
}

/// [`within`] for a count.
pub(super) fn count_within(
    flag: &str,
    limit: &controller_core::limits::Limit,
    v: usize,
) -> Result<usize, Error> {
    limit.check_count(v).map_err(|_| {
        invalid(
            flag,
            v,
            &format!(
                "{} must be between {} and {} ({})",
                limit.what, limit.min, limit.max, limit.reason
            ),
            &omit_hint(flag),
        )
    })
}

/// A count or size flag (any integer type) inside its limit of controller-core's
/// "Command-line counts" ([`controller_core::limits::EPOCHS`], …), with the flag and
/// the range in the message. Every count and size flag of every command goes through
/// this or [`count_within`] (issue 25).
pub(crate) fn count_limit<T: Copy + std::fmt::Display + TryInto<u64>>(
    flag: &str,
    limit: &controller_core::limits::Limit,
    v: T,
) -> Result<T, Error> {
    let as_f64 = v.try_into().map_or(f64::INFINITY, |x: u64| x as f64);
    limit.check(as_f64).map(|_| v).map_err(|_| {
        invalid(
            flag,
            v,
            &format!(
                "{} must be between {} and {} ({})",
                limit.what, limit.min, limit.max, limit.reason
            ),
            &omit_hint(flag),
        )
    })
}

/// Rejects flags that belong to another problem, naming them.
pub(super) fn reject_foreign(problem: &str, given: &[(&str, bool)]) -> Result<(), Error> {
    let foreign: Vec<String> = given
        .iter()
        .filter(|(_, present)| *present)
        .map(|(flag, _)| format!("--{flag}"))
        .collect();
    if foreign.is_empty() {
        Ok(())
    } else {
        Err(Error::Usage(format!(
            "{} {} not apply to --problem {problem}; remove {} or choose the problem {} belong{} to",
            foreign.join(", "),
            if foreign.len() == 1 { "does" } else { "do" },
            if foreign.len() == 1 { "it" } else { "them" },
            if foreign.len() == 1 { "it" } else { "they" },
            if foreign.len() == 1 { "s" } else { "" },
        )))
    }
}
