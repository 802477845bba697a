//! The command-line pass both binaries make before clap parses: a number that
//! starts with `-` is given to the flag before it (`--radius -inf` becomes
//! `--radius=-inf`), so the flag's own check refuses it with what is allowed,
//! instead of clap reading it as short options; and a deprecated spelling of a flag
//! ([`Renamed`]) becomes its new one, with a warning for the user. Also clap's
//! errors as one line ([`one_line`]).

/// A flag spelling kept for one release after its rename: in the subcommand `path`
/// (`["slurm", "submit"]`), the word `old` (alone or as `old=VALUE`) is read as the
/// words `new` (`--jobs` as `--workers`, `--json` as `--format json`).
#[derive(Clone, Copy, Debug)]
pub struct Renamed {
    pub path: &'static [&'static str],
    pub old: &'static str,
    pub new: &'static [&'static str],
}

/// The command line as clap should read it ([`prepare`]), and a warning for each
/// deprecated spelling it had.
#[derive(Debug, Default)]
pub struct Prepared {
    pub args: Vec<std::ffi::OsString>,
    pub deprecated: Vec<String>,
}

/// `cmd` and every subcommand under it with `-1` taken as a value wherever one is
/// expected (clap's setting does not pass down to subcommands by itself).
pub fn negative_numbers_everywhere(mut cmd: clap::Command) -> clap::Command {
    for sub in cmd.get_subcommands_mut() {
        *sub = negative_numbers_everywhere(std::mem::take(sub));
    }
    cmd.allow_negative_numbers(true)
}

/// Whether a word that starts with `-` is a number rather than an option: what Rust
/// reads as one (`-inf`, `-infinity`, `-nan`, `-1e-5`, `-.5`, none of which clap's
/// negative-number test knows), or a `-` and a digit (`-5s`, `-1,2`). No option of
/// meander starts so.
pub fn is_hyphen_number(word: &str) -> bool {
    word.strip_prefix('-')
        .is_some_and(|rest| word.parse::<f64>().is_ok() || rest.starts_with(|c: char| c.is_ascii_digit() || c == '.'))
}

/// `args` with each number that starts with `-` and follows a flag that takes a
/// value joined to it (`--radius -inf` becomes `--radius=-inf`, `-w -1` becomes
/// `-w=-1`), so that clap gives it to the flag, whose own check then refuses it,
/// instead of reading it as short options (`unexpected argument '-i'`). Only such
/// numbers are joined: a flag whose value is missing (`--radius --time 10`) is still
/// said to lack one. Words after `--` (`meander slurm submit ... -- --qos=long`) are
/// left as they are. `cmd` is the built command line ([`clap::Command::build`]),
/// which says what takes a value.
pub fn join_hyphen_numbers(cmd: &clap::Command, args: Vec<std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    prepare(cmd, args, &[]).args
}

/// [`join_hyphen_numbers`], with each spelling of `renamed` replaced by its new one
/// (and said to be deprecated).
pub fn prepare(cmd: &clap::Command, args: Vec<std::ffi::OsString>, renamed: &[Renamed]) -> Prepared {
    let mut out = Prepared { args: Vec::with_capacity(args.len()), deprecated: Vec::new() };
    let mut words = args.into_iter();
    out.args.extend(words.next());
    let mut cmd = cmd;
    let mut path: Vec<&str> = Vec::new();
    let mut words = words.peekable();
    while let Some(word) = words.next() {
        let Some(text) = word.to_str() else {
            out.args.push(word);
            continue;
        };
        if text == "--" {
            out.args.push(word);
            out.args.extend(words);
            break;
        }
        if let Some(sub) = cmd.find_subcommand(text) {
            cmd = sub;
            path.push(sub.get_name());
            out.args.push(word);
            continue;
        }
        let renaming = renamed.iter().find(|r| {
            r.path == path.as_slice() && (text == r.old || text.strip_prefix(r.old).is_some_and(|v| v.starts_with('=')))
        });
        if let Some(r) = renaming {
            out.deprecated.push(format!(
                "{} is deprecated and goes in the next release: use {}",
                r.old,
                r.new.join(" ")
            ));
            let value = &text[r.old.len()..];
            let (last, first) = r.new.split_last().expect("a new spelling");
            out.args.extend(first.iter().map(Into::into));
            out.args.push(format!("{last}{value}").into());
            continue;
        }
        let takes_value = flag_takes_value(cmd, text);
        let next = words.peek().and_then(|w| w.to_str());
        match next {
            Some(value) if takes_value && is_hyphen_number(value) => {
                out.args.push(format!("{text}={value}").into());
                words.next();
            }
            // The flag's value, whatever it reads like (a subcommand's name, say).
            Some(value) if takes_value && !value.starts_with('-') => {
                out.args.push(word);
                out.args.extend(words.next());
            }
            _ => out.args.push(word),
        }
    }
    out
}

/// Whether `word` is a flag of `cmd` (`--name` or `-c`, with no `=`) that takes a value.
fn flag_takes_value(cmd: &clap::Command, word: &str) -> bool {
    let takes = |a: &clap::Arg| a.get_action().takes_values();
    if let Some(name) = word.strip_prefix("--") {
        return !name.contains('=') && cmd.get_arguments().any(|a| a.get_long() == Some(name) && takes(a));
    }
    let mut short = word.strip_prefix('-').unwrap_or("").chars();
    match (short.next(), short.next()) {
        (Some(c), None) => cmd.get_arguments().any(|a| a.get_short() == Some(c) && takes(a)),
        _ => false,
    }
}

/// clap's error as one line: its first line, with the indented list that follows it
/// (the missing arguments, for one) joined on, without the usage block.
pub fn one_line(text: &str) -> String {
    let mut lines = text.lines();
    let mut line = lines.next().unwrap_or("invalid arguments").trim_end().to_string();
    let listed: Vec<&str> =
        lines.take_while(|l| l.starts_with("  ")).map(str::trim).filter(|l| !l.is_empty()).collect();
    if !listed.is_empty() {
        if !line.ends_with(':') {
            line.push(':');
        }
        line.push(' ');
        line.push_str(&listed.join(", "));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A command line shaped like meander's, for the pass.
    fn meander_like() -> clap::Command {
        let flag = |name: &'static str| clap::Arg::new(name).long(name);
        let switch = |name: &'static str| clap::Arg::new(name).long(name).action(clap::ArgAction::SetTrue);
        clap::Command::new("meander")
            .subcommand(clap::Command::new("simulate").arg(flag("radius")).arg(flag("time")))
            .subcommand(clap::Command::new("status").arg(switch("json")))
            .subcommand(clap::Command::new("slurm").subcommand(
                clap::Command::new("submit").arg(flag("jobs")).arg(clap::Arg::new("extra").num_args(0..).last(true)),
            ))
    }

    fn joined(line: &str) -> Vec<String> {
        let mut cmd = negative_numbers_everywhere(meander_like());
        cmd.build();
        let args = std::iter::once("meander").chain(line.split(' ')).map(Into::into).collect();
        join_hyphen_numbers(&cmd, args).into_iter().map(|a| a.into_string().unwrap_or_default()).collect()
    }

    #[test]
    fn numbers_that_start_with_a_minus_are_joined_to_their_flag_only() {
        assert_eq!(
            joined("simulate --radius -inf --time -1e-5"),
            ["meander", "simulate", "--radius=-inf", "--time=-1e-5"]
        );
        // A flag without a value, a flag that takes none, and a word after `--` stay.
        assert_eq!(joined("simulate --radius --time 10"), ["meander", "simulate", "--radius", "--time", "10"]);
        assert_eq!(joined("status --json -1"), ["meander", "status", "--json", "-1"]);
        assert_eq!(
            joined("slurm submit --jobs -2 -- --comment -inf"),
            ["meander", "slurm", "submit", "--jobs=-2", "--", "--comment", "-inf"]
        );
        // A value that reads like a subcommand is a value. No command of meander has
        // both subcommands and a flag with a value, so a made-up one shows it: read
        // as the subcommand, `run` would leave `--n -inf` unjoined (run has no --n).
        let mut made_up = clap::Command::new("m").subcommand(
            clap::Command::new("outer")
                .arg(clap::Arg::new("dir").long("dir"))
                .arg(clap::Arg::new("n").long("n"))
                .subcommand(clap::Command::new("run")),
        );
        made_up.build();
        let args = "m outer --dir run --n -inf".split(' ').map(Into::into).collect();
        let out: Vec<_> = join_hyphen_numbers(&made_up, args).into_iter().map(|a| a.into_string().unwrap()).collect();
        assert_eq!(out, ["m", "outer", "--dir", "run", "--n=-inf"]);
        assert!(is_hyphen_number("-NaN") && is_hyphen_number("-5s") && is_hyphen_number("-.5"));
        // A short flag that takes a value gets its number too.
        let mut short = clap::Command::new("m").arg(clap::Arg::new("workers").long("workers").short('w'));
        short.build();
        let args = "m -w -3".split(' ').map(Into::into).collect();
        let out: Vec<_> = join_hyphen_numbers(&short, args).into_iter().map(|a| a.into_string().unwrap()).collect();
        assert_eq!(out, ["m", "-w=-3"]);
        assert!(!is_hyphen_number("-h") && !is_hyphen_number("--inf") && !is_hyphen_number("inf"));
    }

    #[test]
    fn a_deprecated_spelling_becomes_the_new_one_in_its_subcommand_only() {
        const RENAMED: &[Renamed] = &[
            Renamed { path: &["slurm", "submit"], old: "--jobs", new: &["--workers"] },
            Renamed { path: &["status"], old: "--json", new: &["--format", "json"] },
        ];
        let mut cmd = negative_numbers_everywhere(meander_like());
        cmd.build();
        let prepared = |line: &str| {
            let args = std::iter::once("meander").chain(line.split(' ')).map(Into::into).collect();
            let p = prepare(&cmd, args, RENAMED);
            (p.args.into_iter().map(|a| a.into_string().unwrap_or_default()).collect::<Vec<_>>(), p.deprecated)
        };
        let (args, said) = prepared("slurm submit --jobs=4 -- --jobs 3");
        assert_eq!(args, ["meander", "slurm", "submit", "--workers=4", "--", "--jobs", "3"]);
        assert_eq!(said, ["--jobs is deprecated and goes in the next release: use --workers"]);
        let (args, said) = prepared("status --json");
        assert_eq!(args, ["meander", "status", "--format", "json"]);
        assert_eq!(said.len(), 1);
        // Elsewhere the word is left to clap.
        let (args, said) = prepared("simulate --jobs 3");
        assert_eq!(
            (args, said.len()),
            (vec!["meander".to_string(), "simulate".into(), "--jobs".into(), "3".into()], 0)
        );
    }

    #[test]
    fn a_clap_error_is_one_line() {
        let text =
            "error: the following required arguments were not provided:\n  --dir <DIR>\n  --time <TIME>\n\nUsage: x\n";
        assert_eq!(
            one_line(text),
            "error: the following required arguments were not provided: --dir <DIR>, --time <TIME>"
        );
        assert_eq!(
            one_line("error: invalid value 'x' for '--seed <SEED>': bad\n\nFor more"),
            "error: invalid value 'x' for '--seed <SEED>': bad"
        );
    }
}
