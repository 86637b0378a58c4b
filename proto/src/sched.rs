//! Scheduling policies and CPU lists as the configuration, `panoptes set`, the CLI's `--sched` /
//! `--cpus` and the client library spell them: one parser for all of them.
//!
//! This module only parses and prints; applying a policy to a thread is
//! `panoptes_client::sched` (the daemon uses the same code). It lives in the lowest tier so that
//! `panoptes-config` and `panoptes-client` can both use it without depending on each other.
//!
//! ```
//! use panoptes_proto::sched::{SchedPolicy, parse_cpus};
//!
//! let fifo: SchedPolicy = "fifo:50".parse()?;
//! assert_eq!(fifo, SchedPolicy::Fifo(50));
//! assert!(fifo.is_realtime());
//! assert_eq!(fifo.to_string(), "fifo:50");
//! assert_eq!("nice:-5".parse::<SchedPolicy>()?, SchedPolicy::Nice(-5));
//! assert_eq!(
//!     "fifo:100".parse::<SchedPolicy>().unwrap_err().to_string(),
//!     "the priority of `fifo` must be between 1 and 99 (got 100)"
//! );
//! assert_eq!(parse_cpus("0,2-3")?, vec![0, 2, 3]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use core::fmt;
use core::str::FromStr;

/// Most CPUs a list may name (`CPU_SETSIZE` of glibc): indices are `0..MAX_CPUS`.
pub const MAX_CPUS: usize = 1024;

/// The policies a thread can be given, as written: `fifo:N`, `rr:N` (real-time, priority
/// 1..=99), `other`, `nice:N` (the normal policy at nice -20..=19), `batch`, `idle`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SchedPolicy {
    /// `SCHED_FIFO` at this priority (1..=99).
    Fifo(u8),
    /// `SCHED_RR` at this priority (1..=99).
    Rr(u8),
    /// `SCHED_OTHER` (the normal policy) at nice 0.
    Other,
    /// `SCHED_OTHER` at this nice value (-20..=19).
    Nice(i8),
    /// `SCHED_BATCH`: CPU-bound work the scheduler may delay in favour of interactive threads.
    Batch,
    /// `SCHED_IDLE`: runs only when nothing else wants the CPU.
    Idle,
}

/// The spellings [`SchedPolicy::from_str`] accepts, for error messages.
pub const SCHED_SYNTAX: &str =
    "\"fifo:N\" or \"rr:N\" (N 1..=99), \"other\", \"nice:N\" (N -20..=19), \"batch\" or \"idle\"";

impl SchedPolicy {
    /// The policy's name without its number: `fifo`, `rr`, `other`, `nice`, `batch`, `idle`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            SchedPolicy::Fifo(_) => "fifo",
            SchedPolicy::Rr(_) => "rr",
            SchedPolicy::Other => "other",
            SchedPolicy::Nice(_) => "nice",
            SchedPolicy::Batch => "batch",
            SchedPolicy::Idle => "idle",
        }
    }

    /// Whether this is a real-time policy (`fifo` / `rr`), which needs `CAP_SYS_NICE` or an
    /// `RLIMIT_RTPRIO` of at least its priority.
    #[must_use]
    pub fn is_realtime(self) -> bool {
        matches!(self, SchedPolicy::Fifo(_) | SchedPolicy::Rr(_))
    }
}

impl fmt::Display for SchedPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SchedPolicy::Fifo(p) => write!(f, "fifo:{p}"),
            SchedPolicy::Rr(p) => write!(f, "rr:{p}"),
            SchedPolicy::Nice(n) => write!(f, "nice:{n}"),
            other => f.write_str(other.name()),
        }
    }
}

/// Why a policy string did not parse.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SchedParseError {
    /// Not one of the policy names.
    Unknown(String),
    /// `fifo` / `rr` / `nice` without `:N`.
    MissingNumber(&'static str),
    /// `other`, `batch` or `idle` with a number.
    UnexpectedNumber(&'static str),
    /// The number is not an integer.
    NotANumber(&'static str, String),
    /// The priority or nice value is out of range.
    OutOfRange {
        /// `fifo`, `rr` or `nice`.
        policy: &'static str,
        /// The value given.
        got: i64,
    },
}

impl fmt::Display for SchedParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SchedParseError::Unknown(s) => {
                write!(
                    f,
                    "unknown scheduling policy `{s}`; expected {SCHED_SYNTAX}"
                )
            }
            SchedParseError::MissingNumber(p) if *p == "nice" => {
                write!(f, "`nice` needs a nice value: \"nice:N\" with N -20..=19")
            }
            SchedParseError::MissingNumber(p) => {
                write!(f, "`{p}` needs a priority: \"{p}:N\" with N 1..=99")
            }
            SchedParseError::UnexpectedNumber(p) => write!(f, "`{p}` takes no number"),
            SchedParseError::NotANumber(p, s) => {
                write!(f, "the number of `{p}` must be an integer (got `{s}`)")
            }
            SchedParseError::OutOfRange { policy, got } if *policy == "nice" => {
                write!(f, "the nice value must be between -20 and 19 (got {got})")
            }
            SchedParseError::OutOfRange { policy, got } => write!(
                f,
                "the priority of `{policy}` must be between 1 and 99 (got {got})"
            ),
        }
    }
}

impl std::error::Error for SchedParseError {}

impl FromStr for SchedPolicy {
    type Err = SchedParseError;

    fn from_str(s: &str) -> Result<SchedPolicy, SchedParseError> {
        let s = s.trim();
        let (name, number) = match s.split_once(':') {
            Some((n, v)) => (n.trim(), Some(v.trim())),
            None => (s, None),
        };
        let name: &'static str = match name.to_ascii_lowercase().as_str() {
            "fifo" => "fifo",
            "rr" => "rr",
            "other" => "other",
            "nice" => "nice",
            "batch" => "batch",
            "idle" => "idle",
            _ => return Err(SchedParseError::Unknown(s.to_owned())),
        };
        let value = match (name, number) {
            ("other" | "batch" | "idle", None) => None,
            ("other" | "batch" | "idle", Some(_)) => {
                return Err(SchedParseError::UnexpectedNumber(name));
            }
            (_, None) => return Err(SchedParseError::MissingNumber(name)),
            (_, Some(v)) => Some(
                v.parse::<i64>()
                    .map_err(|_| SchedParseError::NotANumber(name, v.to_owned()))?,
            ),
        };
        let out_of_range = |got| SchedParseError::OutOfRange { policy: name, got };
        Ok(match (name, value) {
            ("fifo" | "rr", Some(p)) => {
                let p = u8::try_from(p)
                    .ok()
                    .filter(|p| (1..=99).contains(p))
                    .ok_or_else(|| out_of_range(p))?;
                if name == "fifo" {
                    SchedPolicy::Fifo(p)
                } else {
                    SchedPolicy::Rr(p)
                }
            }
            ("nice", Some(n)) => SchedPolicy::Nice(
                i8::try_from(n)
                    .ok()
                    .filter(|n| (-20..=19).contains(n))
                    .ok_or_else(|| out_of_range(n))?,
            ),
            ("batch", _) => SchedPolicy::Batch,
            ("idle", _) => SchedPolicy::Idle,
            _ => SchedPolicy::Other,
        })
    }
}

/// Why a CPU list did not parse or is not acceptable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CpusError {
    /// The list names no CPU.
    Empty,
    /// An entry is not a CPU index or range.
    Syntax(String),
    /// A CPU index at or above [`MAX_CPUS`] (or negative).
    OutOfRange(i64),
    /// A CPU listed twice.
    Duplicate(usize),
}

impl fmt::Display for CpusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CpusError::Empty => f.write_str("must list at least one CPU"),
            CpusError::Syntax(s) => write!(
                f,
                "`{s}` is not a CPU index or range (write e.g. \"1\", \"0,1\" or \"0-3\")"
            ),
            CpusError::OutOfRange(c) => write!(
                f,
                "CPU indices must be between 0 and {} (got {c})",
                MAX_CPUS - 1
            ),
            CpusError::Duplicate(c) => write!(f, "CPU {c} is listed twice"),
        }
    }
}

impl std::error::Error for CpusError {}

/// Checks a list of CPU indices (the configuration's `cpus = [..]`): non-empty, each in
/// `0..MAX_CPUS`, none twice. Returns them as `usize` in the order given.
///
/// # Errors
/// The first problem found.
pub fn check_cpus(cpus: &[i64]) -> Result<Vec<usize>, CpusError> {
    if cpus.is_empty() {
        return Err(CpusError::Empty);
    }
    let mut out = Vec::with_capacity(cpus.len());
    for &c in cpus {
        let cpu = usize::try_from(c)
            .ok()
            .filter(|c| *c < MAX_CPUS)
            .ok_or(CpusError::OutOfRange(c))?;
        if out.contains(&cpu) {
            return Err(CpusError::Duplicate(cpu));
        }
        out.push(cpu);
    }
    Ok(out)
}

/// Parses a CPU list as `panoptes set NODE cpus` and `--cpus` take it: indices and ranges
/// separated by commas (`"1"`, `"0,1"`, `"0-3,6"`; brackets and spaces are ignored, so
/// `"[0, 1]"` works too).
///
/// # Errors
/// An entry that is neither an index nor a range, an index out of range, a CPU listed twice, or
/// an empty list.
pub fn parse_cpus(s: &str) -> Result<Vec<usize>, CpusError> {
    let inner = s.trim().trim_start_matches('[').trim_end_matches(']');
    let mut list = Vec::new();
    for part in inner.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let number = |t: &str| {
            t.trim()
                .parse::<i64>()
                .map_err(|_| CpusError::Syntax(part.to_owned()))
        };
        match part.split_once('-').filter(|(a, _)| !a.trim().is_empty()) {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b)?);
                if b < a {
                    return Err(CpusError::Syntax(part.to_owned()));
                }
                if b >= MAX_CPUS as i64 {
                    return Err(CpusError::OutOfRange(b));
                }
                list.extend(a..=b);
            }
            None => list.push(number(part)?),
        }
    }
    check_cpus(&list)
}

/// `0,1,3` for a CPU list (the inverse of [`parse_cpus`] up to ranges).
#[must_use]
pub fn format_cpus(cpus: &[usize]) -> String {
    let mut out = String::new();
    for (i, c) in cpus.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        out.push_str(&c.to_string());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_policy_parses_and_prints_back() {
        for (text, want) in [
            ("fifo:1", SchedPolicy::Fifo(1)),
            ("fifo:99", SchedPolicy::Fifo(99)),
            ("rr:50", SchedPolicy::Rr(50)),
            ("other", SchedPolicy::Other),
            ("nice:-20", SchedPolicy::Nice(-20)),
            ("nice:19", SchedPolicy::Nice(19)),
            ("batch", SchedPolicy::Batch),
            ("idle", SchedPolicy::Idle),
        ] {
            let got: SchedPolicy = text.parse().expect(text);
            assert_eq!(got, want, "{text}");
            assert_eq!(got.to_string(), text);
        }
        assert_eq!(" FIFO : 7 ".parse(), Ok(SchedPolicy::Fifo(7)));
    }

    #[test]
    fn bad_policies_say_why() {
        let err = |s: &str| s.parse::<SchedPolicy>().expect_err(s).to_string();
        assert_eq!(
            err("fifo:0"),
            "the priority of `fifo` must be between 1 and 99 (got 0)"
        );
        assert_eq!(
            err("rr:-1"),
            "the priority of `rr` must be between 1 and 99 (got -1)"
        );
        assert_eq!(
            err("nice:20"),
            "the nice value must be between -20 and 19 (got 20)"
        );
        assert_eq!(
            err("fifo"),
            "`fifo` needs a priority: \"fifo:N\" with N 1..=99"
        );
        assert_eq!(
            err("nice"),
            "`nice` needs a nice value: \"nice:N\" with N -20..=19"
        );
        assert_eq!(err("batch:3"), "`batch` takes no number");
        assert_eq!(
            err("fifo:x"),
            "the number of `fifo` must be an integer (got `x`)"
        );
        assert!(err("deadline").starts_with("unknown scheduling policy `deadline`; expected"));
        assert!(err("").starts_with("unknown scheduling policy ``"));
    }

    #[test]
    fn cpu_lists() {
        assert_eq!(parse_cpus("1"), Ok(vec![1]));
        assert_eq!(parse_cpus("0,1"), Ok(vec![0, 1]));
        assert_eq!(parse_cpus("[0, 1]"), Ok(vec![0, 1]));
        assert_eq!(parse_cpus("0-2,5"), Ok(vec![0, 1, 2, 5]));
        assert_eq!(parse_cpus(""), Err(CpusError::Empty));
        assert_eq!(parse_cpus("0,0"), Err(CpusError::Duplicate(0)));
        assert_eq!(parse_cpus("-1"), Err(CpusError::OutOfRange(-1)));
        assert_eq!(parse_cpus("a"), Err(CpusError::Syntax("a".into())));
        assert_eq!(parse_cpus("3-1"), Err(CpusError::Syntax("3-1".into())));
        assert_eq!(parse_cpus("1024"), Err(CpusError::OutOfRange(1024)));
        assert_eq!(check_cpus(&[-1]), Err(CpusError::OutOfRange(-1)));
        assert_eq!(format_cpus(&[0, 1, 3]), "0,1,3");
    }
}
