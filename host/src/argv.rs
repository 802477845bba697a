//! The command-line pass both binaries make before clap parses: a number that
//! starts with `-` is given to the flag before it (`--radius -inf` becomes
//! `--radius=-inf`), so the flag's own check refuses it with what is allowed,
//! instead of clap reading it as short options.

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

/// `args` with each number that starts with `-` and follows a long flag that takes a
/// value joined to it (`--radius -inf` becomes `--radius=-inf`), so that clap gives
/// it to the flag, whose own check then refuses it, instead of reading it as short
/// options (`unexpected argument '-i'`). Only such numbers are joined: a flag whose
/// value is missing (`--radius --time 10`) is still said to lack one. Words after
/// `--` (`meander slurm submit ... -- --qos=long`) are left as they are. `cmd` is
/// the built command line ([`clap::Command::build`]), which says what takes a value.
pub fn join_hyphen_numbers(cmd: &clap::Command, args: Vec<std::ffi::OsString>) -> Vec<std::ffi::OsString> {
    let mut out = Vec::with_capacity(args.len());
    let mut words = args.into_iter();
    out.extend(words.next());
    let mut cmd = cmd;
    let mut words = words.peekable();
    while let Some(word) = words.next() {
        let Some(text) = word.to_str() else {
            out.push(word);
            continue;
        };
        if text == "--" {
            out.push(word);
            out.extend(words);
            break;
        }
        if let Some(sub) = cmd.find_subcommand(text) {
            cmd = sub;
            out.push(word);
            continue;
        }
        let takes_value = text.strip_prefix("--").filter(|name| !name.contains('=')).is_some_and(|name| {
            cmd.get_arguments().any(|a| a.get_long() == Some(name) && a.get_action().takes_values())
        });
        let next = words.peek().and_then(|w| w.to_str());
        match next {
            Some(value) if takes_value && is_hyphen_number(value) => {
                out.push(format!("{text}={value}").into());
                words.next();
            }
            // The flag's value, whatever it reads like (a subcommand's name, say).
            Some(value) if takes_value && !value.starts_with('-') => {
                out.push(word);
                out.extend(words.next());
            }
            _ => out.push(word),
        }
    }
    out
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
        assert!(!is_hyphen_number("-h") && !is_hyphen_number("--inf") && !is_hyphen_number("inf"));
    }
}
