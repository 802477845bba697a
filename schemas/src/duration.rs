//! The one grammar of durations, for every flag and spec field that takes one:
//! a number of seconds (`90`), or a number with a unit (`500ms`, `90s`, `5m`,
//! `2h`, `1d`; fractions allowed, `1.5h`). Where a walltime is meant, SLURM's clock
//! forms too: `D-HH:MM:SS`, `D-HH:MM`, `D-HH`, `HH:MM:SS` and `MM:SS`; where a wait
//! may be endless, `never`.
//!
//! The parsers are what clap's `value_parser` takes, so that a refused flag reads
//! `invalid value 'X' for '--flag <FLAG>': "X" is not a duration: use ...`, the
//! same for every flag.

use std::time::Duration;

/// The longest duration taken: about 31,700 years, far beyond any run, short of
/// where milliseconds stop being exact in an f64.
const LONGEST_MS: f64 = 1e15;

/// What is accepted, said the same way by every refusal.
const ACCEPTED: &str = "use seconds (90) or a number with a unit: 500ms, 90s, 5m, 2h, 1d";

/// A text that is not a duration.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{text:?} is not a {what}{}: {ACCEPTED}{}{}", detail_text(.detail), if *.walltime { ", or SLURM's D-HH:MM:SS or HH:MM:SS" } else { "" }, if *.never { ", or never" } else { "" })]
pub struct DurationError {
    pub text: String,
    /// Why, where there is more to say than that it is not one (a field out of range).
    pub detail: Option<String>,
    what: &'static str,
    walltime: bool,
    never: bool,
}

fn detail_text(d: &Option<String>) -> String {
    d.as_ref().map(|d| format!(" ({d})")).unwrap_or_default()
}

impl DurationError {
    fn duration(text: &str, detail: Option<String>) -> DurationError {
        DurationError { text: text.to_string(), detail, what: "duration", walltime: false, never: false }
    }
    fn walltime(text: &str, detail: Option<String>) -> DurationError {
        DurationError { text: text.to_string(), detail, what: "walltime", walltime: true, never: false }
    }
}

/// A duration: seconds, or a number with a unit.
pub fn parse(text: &str) -> Result<Duration, DurationError> {
    parse_units(text).map_err(|detail| DurationError::duration(text, detail))
}

/// A duration, or `never` ([`Duration::MAX`]): for a wait that may be endless.
pub fn parse_or_never(text: &str) -> Result<Duration, DurationError> {
    if text.trim() == "never" {
        return Ok(Duration::MAX);
    }
    parse(text).map_err(|e| DurationError { never: true, ..e })
}

/// A walltime: anything [`parse`] takes, or one of SLURM's clock forms.
pub fn parse_walltime(text: &str) -> Result<Duration, DurationError> {
    let t = text.trim();
    if t.contains(':') || t.contains('-') && !t.starts_with('-') {
        return clock_seconds(t).map(Duration::from_secs).map_err(|d| DurationError::walltime(text, Some(d)));
    }
    parse_units(text).map_err(|detail| DurationError::walltime(text, detail))
}

/// Milliseconds of a duration, for the spec's fields and the lease timing.
pub fn parse_ms(text: &str) -> Result<u64, DurationError> {
    parse(text).map(|d| d.as_millis() as u64)
}

fn parse_units(text: &str) -> Result<Duration, Option<String>> {
    let t = text.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.' || c == 'e' || c == 'E')).unwrap_or(t.len());
    // `1e3s` is a number with a unit; a bare `e` is not.
    let (num, unit) = t.split_at(split);
    let value: f64 = num.parse().map_err(|_| None)?;
    let ms_per = match unit.trim() {
        "" | "s" | "sec" => 1e3,
        "ms" => 1.0,
        "m" | "min" => 60e3,
        "h" => 3600e3,
        "d" => 86_400e3,
        _ => return Err(None),
    };
    let ms = value * ms_per;
    if !ms.is_finite() || ms > LONGEST_MS {
        return Err(Some("longer than any run".into()));
    }
    Ok(Duration::from_micros((ms * 1e3).round() as u64))
}

/// Seconds of a SLURM clock form (`MM:SS`, `HH:MM:SS`, `D-HH`, `D-HH:MM`,
/// `D-HH:MM:SS`; a bare number is minutes, as sbatch reads it); the error says why.
pub fn clock_seconds(text: &str) -> Result<u64, String> {
    let field = |t: &str, what: &str| -> Result<u64, String> {
        if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
            return Err(format!("the {what} are not a whole number"));
        }
        t.parse::<u64>().map_err(|_| format!("the {what} are too many"))
    };
    let below = |v: u64, limit: u64, what: &str| {
        if v >= limit { Err(format!("{what} must be below {limit}")) } else { Ok(v) }
    };
    let (days, clock) = match text.trim().split_once('-') {
        Some((d, rest)) => (Some(field(d, "days")?), rest),
        None => (None, text.trim()),
    };
    let parts: Vec<&str> = clock.split(':').collect();
    let (h, m, s) = match (days, parts.as_slice()) {
        (None, [m]) => (0, field(m, "minutes")?, 0),
        (None, [m, s]) => (0, field(m, "minutes")?, below(field(s, "seconds")?, 60, "seconds")?),
        (None, [h, m, s]) => (
            field(h, "hours")?,
            below(field(m, "minutes")?, 60, "minutes")?,
            below(field(s, "seconds")?, 60, "seconds")?,
        ),
        (Some(_), [h]) => (below(field(h, "hours")?, 24, "hours")?, 0, 0),
        (Some(_), [h, m]) => (below(field(h, "hours")?, 24, "hours")?, below(field(m, "minutes")?, 60, "minutes")?, 0),
        (Some(_), [h, m, s]) => (
            below(field(h, "hours")?, 24, "hours")?,
            below(field(m, "minutes")?, 60, "minutes")?,
            below(field(s, "seconds")?, 60, "seconds")?,
        ),
        _ => return Err("too many ':'-separated fields".into()),
    };
    days.unwrap_or(0)
        .checked_mul(86_400)
        .and_then(|d| h.checked_mul(3600).and_then(|h| d.checked_add(h)))
        .and_then(|x| m.checked_mul(60).and_then(|m| x.checked_add(m)))
        .and_then(|x| x.checked_add(s))
        .ok_or_else(|| "longer than any run".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spelling_of_the_grammar() {
        let s = Duration::from_secs;
        for (text, d) in [
            ("90", s(90)),
            ("90s", s(90)),
            (" 90 s ", s(90)),
            ("500ms", Duration::from_millis(500)),
            ("5m", s(300)),
            ("5min", s(300)),
            ("2h", s(7200)),
            ("1d", s(86_400)),
            ("1.5h", s(5400)),
            ("0", s(0)),
            ("1e3", s(1000)),
        ] {
            assert_eq!(parse(text), Ok(d), "{text}");
            assert_eq!(parse_walltime(text), Ok(d), "{text}");
        }
        for (text, secs) in
            [("1-00:00:00", 86_400), ("2-12:30", 217_800), ("1-6", 108_000), ("01:30:00", 5400), ("90:00", 5400)]
        {
            assert_eq!(parse_walltime(text), Ok(s(secs)), "{text}");
            assert!(parse(text).is_err(), "{text} is a walltime only");
        }
        assert_eq!(clock_seconds("30"), Ok(1800), "a bare number is minutes to SLURM");
    }

    #[test]
    fn anything_else_is_refused_in_the_same_words() {
        for text in ["", "x", "3 weeks", "-1s", "-5", "1h30m", "s", "inf", "nan", "1e300"] {
            let e = parse(text).expect_err(text).to_string();
            assert!(e.starts_with(&format!("{text:?} is not a duration")), "{e}");
            assert!(e.ends_with("use seconds (90) or a number with a unit: 500ms, 90s, 5m, 2h, 1d"), "{e}");
        }
        for text in ["1:75:00", "1-25:00", "1:2:3:4", "a:b", "x"] {
            let e = parse_walltime(text).expect_err(text).to_string();
            assert!(e.starts_with(&format!("{text:?} is not a walltime")), "{e}");
            assert!(e.ends_with(", or SLURM's D-HH:MM:SS or HH:MM:SS"), "{e}");
        }
        assert!(parse_walltime("1:75:00").unwrap_err().to_string().contains("(minutes must be below 60)"));
        assert_eq!(parse_or_never("never"), Ok(Duration::MAX));
        assert_eq!(parse_or_never("90"), Ok(Duration::from_secs(90)));
        assert!(parse_or_never("forever").unwrap_err().to_string().ends_with("2h, 1d, or never"));
    }
}
