//! The user guide cannot rot: README.md and the pages of docs/ checked against the
//! repository and the binaries of this build.
//! - Every page under docs/ is listed in docs/SUMMARY.md, and every relative link or
//!   image in README.md and docs/ points at a file of the repository (and an anchor at
//!   a heading of its page). Links leave the repository only as code spans.
//! - docs/reference.md's command section is the `--help` of every command of `meander`
//!   and `meander-worker`; `UPDATE_REFERENCE=1` rewrites it from the binaries.
//! - The fenced blocks marked runnable (```` ```sh runnable ````) run, page by page in
//!   the order of SUMMARY.md, in one scratch folder that holds the example campaign,
//!   with this build's binaries first on `PATH`; a non-zero exit fails the test.
//! - README.md has at most 150 lines, and no page tells the history of a change
//!   (that belongs in git and CHANGELOG.md).

use std::collections::{BTreeSet, HashMap};
use std::path::{Component, Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use support::{Scratch, bin, exit_within};

/// The longest a runnable block may take (the example campaign is the longest).
const BLOCK_LIMIT: Duration = Duration::from_secs(900);
const README_MAX_LINES: usize = 150;
/// Phrases that tell a change's history, looked for in prose (outside fenced blocks).
const HISTORY_PHRASES: [&str; 5] = ["until 20", "used to", "it used", "before 20", "it waited"];
const BEGIN_COMMANDS: &str = "<!-- BEGIN GENERATED: commands";
const END_COMMANDS: &str = "<!-- END GENERATED: commands -->";

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is in the repository").to_path_buf()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// Every `.md` file under docs/, relative to the repository.
fn doc_pages() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let entries = std::fs::read_dir(dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()));
        for entry in entries {
            let path = entry.expect("a folder entry").path();
            if path.is_dir() {
                walk(&path, out);
            } else if path.extension().is_some_and(|x| x == "md") {
                out.push(path);
            }
        }
    }
    let mut pages = Vec::new();
    walk(&repo().join("docs"), &mut pages);
    pages.sort();
    pages
}

/// README.md and every page of docs/.
fn all_pages() -> Vec<PathBuf> {
    let mut pages = vec![repo().join("README.md")];
    pages.extend(doc_pages());
    pages
}

/// A line of a page, and whether it is inside a fenced block.
struct Line<'a> {
    number: usize,
    text: &'a str,
    fenced: bool,
}

/// The lines of `text`, fence lines themselves counted as fenced.
fn lines(text: &str) -> Vec<Line<'_>> {
    let mut fence: Option<&str> = None;
    let mut out = Vec::new();
    for (i, text) in text.lines().enumerate() {
        let trimmed = text.trim_start();
        let marker = ["```", "~~~"].into_iter().find(|m| trimmed.starts_with(m));
        let fenced = match (fence, marker) {
            (None, Some(m)) => {
                fence = Some(m);
                true
            }
            (Some(open), Some(m)) if open == m && trimmed.trim_end() == m => {
                fence = None;
                true
            }
            (Some(_), _) => true,
            (None, None) => false,
        };
        out.push(Line { number: i + 1, text, fenced });
    }
    out
}

/// `text` without its code spans (`` `...` ``), which hold no links.
fn without_code_spans(text: &str) -> String {
    let mut out = String::new();
    let mut rest = text;
    while let Some(start) = rest.find('`') {
        out.push_str(&rest[..start]);
        let ticks = rest[start..].chars().take_while(|&c| c == '`').count();
        let after = &rest[start + ticks..];
        match after.find(&"`".repeat(ticks)) {
            Some(end) => rest = &after[end + ticks..],
            None => {
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out
}

/// The targets of the inline links and images of a line of prose: `[..](target)`.
fn link_targets(prose: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = prose;
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        let Some(end) = after.find(')') else { break };
        let target = after[..end].split_whitespace().next().unwrap_or("").trim_matches(|c| c == '<' || c == '>');
        out.push(target.to_string());
        rest = &after[end..];
    }
    out
}

/// GitHub's anchor of a heading: lower case, punctuation dropped, spaces as `-`.
fn slug(heading: &str) -> String {
    let text = without_code_spans_keeping_text(heading);
    text.trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// A heading's text with the backticks of its code spans removed (GitHub keeps the
/// words of a code span in the anchor).
fn without_code_spans_keeping_text(heading: &str) -> String {
    heading.replace('`', "")
}

/// The anchors of a page's headings (a repeated heading gets `-1`, `-2`, ...).
fn anchors(text: &str) -> BTreeSet<String> {
    let mut seen: HashMap<String, usize> = HashMap::new();
    let mut out = BTreeSet::new();
    for line in lines(text).iter().filter(|l| !l.fenced) {
        let Some(heading) = line.text.strip_prefix('#') else { continue };
        let heading = heading.trim_start_matches('#');
        if !heading.starts_with(' ') {
            continue;
        }
        let base = slug(heading);
        let n = seen.entry(base.clone()).or_insert(0);
        out.insert(if *n == 0 { base.clone() } else { format!("{base}-{n}") });
        *n += 1;
    }
    out
}

/// `path` with `.` and `..` resolved without touching the file system.
fn normalise(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            Component::ParentDir => {
                out.pop();
            }
            Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

/// What is wrong with each link of `page`, one line each.
fn broken_links(page: &Path) -> Vec<String> {
    let root = repo();
    let text = read(page);
    let name = page.strip_prefix(&root).unwrap_or(page).display().to_string();
    let mut problems = Vec::new();
    for line in lines(&text).iter().filter(|l| !l.fenced) {
        for target in link_targets(&without_code_spans(line.text)) {
            let at = format!("{name}:{}: `{target}`", line.number);
            if target.contains("://") || target.starts_with("mailto:") {
                problems.push(format!("{at}: a link out of the repository (write it as a code span)"));
                continue;
            }
            let (file, anchor) = target.split_once('#').map_or((target.as_str(), None), |(f, a)| (f, Some(a)));
            let resolved =
                if file.is_empty() { page.to_path_buf() } else { normalise(&page.parent().unwrap().join(file)) };
            if !resolved.starts_with(&root) {
                problems.push(format!("{at}: leaves the repository (write it as a code span)"));
            } else if !resolved.exists() {
                problems.push(format!("{at}: no such file"));
            } else if let Some(anchor) = anchor
                && resolved.extension().is_some_and(|x| x == "md")
                && !anchors(&read(&resolved)).contains(anchor)
            {
                problems.push(format!("{at}: no heading with that anchor"));
            }
        }
    }
    problems
}

#[test]
fn every_page_is_in_the_summary_and_no_link_is_broken() {
    let root = repo();
    let summary_path = root.join("docs/SUMMARY.md");
    let summary = read(&summary_path);
    let listed: BTreeSet<PathBuf> = lines(&summary)
        .iter()
        .filter(|l| !l.fenced)
        .flat_map(|l| link_targets(&without_code_spans(l.text)))
        .map(|t| normalise(&root.join("docs").join(t.split('#').next().unwrap_or(""))))
        .collect();
    let unlisted: Vec<String> = doc_pages()
        .into_iter()
        .filter(|p| *p != summary_path && !listed.contains(p))
        .map(|p| p.strip_prefix(&root).unwrap_or(&p).display().to_string())
        .collect();
    assert!(unlisted.is_empty(), "pages not listed in docs/SUMMARY.md: {unlisted:?}");
    let problems: Vec<String> = all_pages().iter().flat_map(|p| broken_links(p)).collect();
    assert!(problems.is_empty(), "broken links:\n{}", problems.join("\n"));
}

#[test]
fn the_link_checker_finds_what_it_must() {
    assert_eq!(link_targets("see [a](b.md) and ![c](img/d.png#x)"), ["b.md", "img/d.png#x"]);
    assert!(link_targets(&without_code_spans("`[a](b.md)` and ``x`[c](d)`y``")).is_empty());
    assert_eq!(slug("JSON documents and `schema` versions!"), "json-documents-and-schema-versions");
    let a = anchors("# A\n```\n# not a heading\n```\n## A\n### B c\n");
    assert_eq!(a, ["a", "a-1", "b-c"].map(String::from).into_iter().collect());
    let l = lines("x\n```sh\n# y\n```\nz");
    assert_eq!(l.iter().map(|l| l.fenced).collect::<Vec<_>>(), [false, true, true, true, false]);
}

/// `binary ARGS --help`, with the environment that would change it removed.
fn help(binary: &Path, args: &[String]) -> String {
    let out = Command::new(binary)
        .args(args)
        .arg("--help")
        .env_remove("MEANDER_DIR")
        .env_remove("RUST_LOG")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", binary.display()));
    assert!(
        out.status.success(),
        "{} {} --help failed: {}",
        binary.display(),
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).expect("UTF-8 help");
    text.lines().map(str::trim_end).collect::<Vec<_>>().join("\n").trim_end().to_string()
}

/// The subcommands a help text lists under `Commands:` (but `help`).
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| l.trim_end() != "Commands:")
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(String::from)
        .collect()
}

/// The reference's command section: every command's help, depth first.
fn commands_section() -> String {
    fn add(out: &mut String, name: &str, binary: &Path, path: Vec<String>) {
        let text = help(binary, &path);
        let title = std::iter::once(name.to_string()).chain(path.iter().cloned()).collect::<Vec<_>>().join(" ");
        out.push_str(&format!("\n### `{title}`\n\n```text\n{text}\n```\n"));
        for sub in subcommands(&text) {
            let mut deeper = path.clone();
            deeper.push(sub);
            add(out, name, binary, deeper);
        }
    }
    let mut out = String::new();
    for name in ["meander", "meander-worker"] {
        add(&mut out, name, &bin(name), Vec::new());
    }
    out
}

#[test]
fn the_reference_matches_every_commands_help() {
    let path = repo().join("docs/reference.md");
    let text = read(&path);
    let begin = text.find(BEGIN_COMMANDS).expect("docs/reference.md has the BEGIN GENERATED: commands marker");
    let body_start = begin + text[begin..].find('\n').expect("a line after the marker") + 1;
    let end = text.find(END_COMMANDS).expect("docs/reference.md has the END GENERATED: commands marker");
    let generated = commands_section();
    assert!(generated.contains("### `meander simulate`") && generated.contains("### `meander-worker`"));
    if text[body_start..end] == generated {
        return;
    }
    if std::env::var("UPDATE_REFERENCE").as_deref() == Ok("1") {
        let updated = format!("{}{generated}{}", &text[..body_start], &text[end..]);
        std::fs::write(&path, updated).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        eprintln!("rewrote the command section of {}", path.display());
        return;
    }
    let old: Vec<&str> = text[body_start..end].lines().collect();
    let new: Vec<&str> = generated.lines().collect();
    let first = (0..old.len().max(new.len())).find(|&i| old.get(i) != new.get(i)).unwrap_or(0);
    panic!(
        "docs/reference.md's command section differs from the binaries' --help at its line {}:\n  page:   {:?}\n  --help: {:?}\n\
         regenerate it: UPDATE_REFERENCE=1 cargo test --release -p tests --test docs",
        first + 1,
        old.get(first),
        new.get(first)
    );
}

/// A fenced block to run: where it is and what it says.
struct Block {
    page: String,
    line: usize,
    code: String,
}

/// The blocks whose info string is a shell and `runnable`, in the page's order.
fn runnable_blocks(page: &Path) -> Vec<Block> {
    let text = read(page);
    let name = page.strip_prefix(repo()).unwrap_or(page).display().to_string();
    let mut blocks = Vec::new();
    let mut current: Option<Block> = None;
    for line in lines(&text) {
        let trimmed = line.text.trim();
        match current.take() {
            None => {
                let info: Vec<&str> = trimmed.strip_prefix("```").unwrap_or("").split_whitespace().collect();
                if matches!(info.first(), Some(&"sh") | Some(&"bash")) && info.contains(&"runnable") {
                    current = Some(Block { page: name.clone(), line: line.number, code: String::new() });
                }
            }
            Some(block) if trimmed == "```" => blocks.push(block),
            Some(mut block) => {
                block.code.push_str(line.text);
                block.code.push('\n');
                current = Some(block);
            }
        }
    }
    blocks
}

/// README.md, then the pages of docs/SUMMARY.md in its order (each once).
fn pages_in_reading_order() -> Vec<PathBuf> {
    let root = repo();
    let mut order = vec![root.join("README.md")];
    for line in lines(&read(&root.join("docs/SUMMARY.md"))).iter().filter(|l| !l.fenced) {
        for target in link_targets(&without_code_spans(line.text)) {
            let page = normalise(&root.join("docs").join(target.split('#').next().unwrap_or("")));
            if page.exists() && !order.contains(&page) {
                order.push(page);
            }
        }
    }
    order
}

#[test]
fn the_guides_runnable_examples_run() {
    let blocks: Vec<Block> = pages_in_reading_order().iter().flat_map(|p| runnable_blocks(p)).collect();
    assert!(
        blocks.iter().any(|b| b.code.contains("meander run examples/mini.toml")),
        "no runnable block runs the example campaign: is getting-started.md's block still marked `sh runnable`?"
    );
    let scratch = Scratch::new("guide");
    std::fs::create_dir_all(scratch.join("examples")).expect("a scratch folder");
    std::fs::copy(repo().join("examples/mini.toml"), scratch.join("examples/mini.toml")).expect("the example spec");
    let bin_dir = bin("meander").parent().expect("the binaries' folder").to_path_buf();
    let path = std::env::join_paths(
        std::iter::once(bin_dir).chain(std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default())),
    )
    .expect("a PATH");
    for block in &blocks {
        eprintln!("running {}:{}", block.page, block.line);
        if let Err(why) = run_block(block, &scratch, &path) {
            panic!("{why}");
        }
    }
}

/// Runs `block` with bash (`-euo pipefail`: any failing command fails it) in `dir`,
/// with `path` as `PATH`: Err with its page, line, code and last output lines if it
/// exits non-zero or outlives [`BLOCK_LIMIT`].
fn run_block(block: &Block, dir: &Path, path: &std::ffi::OsStr) -> Result<(), String> {
    let log = dir.join(format!("block-{}-{}.log", block.page.replace('/', "_"), block.line));
    let log_file = std::fs::File::create(&log).expect("a log file");
    let mut child = Command::new("bash")
        .args(["-euo", "pipefail", "-c", &block.code])
        .current_dir(dir)
        .env("PATH", path)
        .env_remove("MEANDER_DIR")
        .stdin(Stdio::null())
        .stdout(log_file.try_clone().expect("a log file"))
        .stderr(log_file)
        .spawn()
        .expect("bash");
    let status = exit_within(&mut child, BLOCK_LIMIT);
    if status.is_none() {
        let _ = child.kill();
        let _ = child.wait();
    }
    let output = read(&log);
    let tail: Vec<&str> = output.lines().rev().take(20).collect::<Vec<_>>().into_iter().rev().collect();
    let at = format!("{}:{}", block.page, block.line);
    match status {
        Some(s) if s.success() => Ok(()),
        Some(s) => Err(format!(
            "{at}: the block failed ({s}):\n{}\n--- its output, last lines:\n{}",
            block.code,
            tail.join("\n")
        )),
        None => Err(format!("{at}: the block did not end within {BLOCK_LIMIT:?}:\n{}", block.code)),
    }
}

#[test]
fn a_failing_block_fails() {
    let dir = Scratch::new("failing-block");
    let path = std::env::var_os("PATH").unwrap_or_default();
    let block = |code: &str| Block { page: "page.md".into(), line: 7, code: code.into() };
    assert_eq!(run_block(&block("true\necho fine\n"), &dir, &path), Ok(()));
    let e = run_block(&block("echo said this\nfalse\necho never\n"), &dir, &path).unwrap_err();
    assert!(e.starts_with("page.md:7: the block failed") && e.contains("said this"), "{e}");
    assert!(run_block(&block("false | cat\n"), &dir, &path).is_err(), "a failing command in a pipe fails the block");
    let blocks = {
        let page = dir.join("page.md");
        std::fs::write(&page, "```sh runnable\necho a\n```\n```sh\necho b\n```\n  ```bash runnable\n  echo c\n  ```\n")
            .expect("a page");
        runnable_blocks(&page)
    };
    assert_eq!(blocks.iter().map(|b| (b.line, b.code.trim())).collect::<Vec<_>>(), [(1, "echo a"), (7, "echo c")]);
}

/// The first history phrase or date in the prose of `text`, with its line.
fn history_in(text: &str) -> Option<(usize, String)> {
    for line in lines(text).iter().filter(|l| !l.fenced) {
        let lower = line.text.to_lowercase();
        if let Some(p) = HISTORY_PHRASES.iter().find(|p| lower.contains(*p)) {
            return Some((line.number, format!("\"{p}\"")));
        }
        if let Some(date) = date_in(line.text) {
            return Some((line.number, format!("the date {date}")));
        }
    }
    None
}

/// A date `20YY-MM-DD` (or `20YY-MM-`) in `text`.
fn date_in(text: &str) -> Option<&str> {
    let b = text.as_bytes();
    (0..b.len().saturating_sub(7)).find_map(|i| {
        let w = &b[i..i + 8];
        let digits = |r: std::ops::Range<usize>| w[r].iter().all(u8::is_ascii_digit);
        let alone = i == 0 || !b[i - 1].is_ascii_digit();
        (alone && w.starts_with(b"20") && digits(2..4) && w[4] == b'-' && digits(5..7) && w[7] == b'-')
            .then(|| &text[i..i + 8])
    })
}

#[test]
fn the_readme_is_one_screen_and_no_page_tells_history() {
    let readme = read(&repo().join("README.md"));
    let n = readme.lines().count();
    assert!(n <= README_MAX_LINES, "README.md has {n} lines: at most {README_MAX_LINES} (move the rest into docs/)");
    let found: Vec<String> = all_pages()
        .iter()
        .filter_map(|p| {
            history_in(&read(p))
                .map(|(line, what)| format!("{}:{line}: {what}", p.strip_prefix(repo()).unwrap_or(p).display()))
        })
        .collect();
    assert!(found.is_empty(), "history in the guide (it belongs in git and CHANGELOG.md):\n{}", found.join("\n"));
    assert_eq!(history_in("a\nuntil 2026-12-17 it was\n"), Some((2, "\"until 20\"".into())));
    assert_eq!(history_in("made on 2026-12-18\n"), Some((1, "the date 2026-12-".into())));
    assert_eq!(history_in("```text\n2026-01-01T00:00:00Z INFO\n```\n"), None);
}

/// The workspace's crates as `cargo metadata` sees them: (folder, crate) -> the
/// workspace crates it depends on for its library and binaries.
fn workspace_crates() -> BTreeSet<(String, String, BTreeSet<String>)> {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--no-deps", "--offline", "--format-version", "1"])
        .current_dir(repo())
        .output()
        .expect("cargo metadata");
    assert!(out.status.success(), "cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata's JSON");
    let packages = meta["packages"].as_array().expect("packages");
    let names: BTreeSet<&str> = packages.iter().filter_map(|p| p["name"].as_str()).collect();
    packages
        .iter()
        .map(|p| {
            let manifest = Path::new(p["manifest_path"].as_str().expect("a manifest path"));
            let folder = manifest.parent().and_then(Path::file_name).expect("a folder").to_string_lossy();
            let uses = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter(|d| d["kind"].is_null() && names.contains(d["name"].as_str().unwrap_or("")))
                .filter_map(|d| d["name"].as_str().map(String::from))
                .collect();
            (format!("{folder}/"), p["name"].as_str().expect("a name").to_string(), uses)
        })
        .collect()
}

#[test]
fn the_readmes_crate_table_is_the_workspace() {
    let readme = read(&repo().join("README.md"));
    let table: BTreeSet<(String, String, BTreeSet<String>)> = readme
        .lines()
        .skip_while(|l| l.trim() != "## The crates")
        .filter(|l| l.starts_with("| `"))
        .map(|l| {
            let cells: Vec<&str> = l.trim_matches('|').split('|').map(str::trim).collect();
            let uses = cells[3].split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect();
            (cells[0].trim_matches('`').to_string(), cells[1].trim_matches('`').to_string(), uses)
        })
        .collect();
    assert_eq!(table, workspace_crates(), "README.md's crate table (folder, crate, uses) against cargo metadata");
}
