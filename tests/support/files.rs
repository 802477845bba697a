//! Files of the tests: scratch folders (fresh at each run, one per test), files
//! written into them, and golden files compared byte for byte.

use std::ffi::OsStr;
use std::ops::Deref;
use std::path::{Path, PathBuf};

/// A fresh, empty folder for one test, `meander-<test program>-<name>-<pid>` in the
/// temporary folder: `name` tells the tests of one program apart, the pid two runs.
/// It is left behind; a [`Scratch`] is removed when its test passes.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("meander-{}-{name}-{}", test_program(), std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("cannot create {}: {e}", d.display()));
    d
}

/// [`scratch`], with `spec` written to `spec.toml` in it.
pub fn scratch_with_spec(name: &str, spec: &str) -> PathBuf {
    let d = scratch(name);
    write(&d.join("spec.toml"), spec);
    d
}

/// The name of the running test program (cargo names it `<name>-<hash>`).
fn test_program() -> String {
    let exe = std::env::current_exe().expect("the test's own path");
    let stem = exe.file_stem().and_then(OsStr::to_str).unwrap_or("test");
    stem.rsplit_once('-').map_or(stem, |(name, _)| name).to_string()
}

/// A [`scratch`] folder that is removed when dropped, unless its test is failing:
/// then it is kept for a look, and named on stderr. It derefs to its path.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Scratch {
        Scratch(scratch(name))
    }

    /// [`Scratch::new`], with `spec` written to `spec.toml` in it.
    pub fn with_spec(name: &str, spec: &str) -> Scratch {
        Scratch(scratch_with_spec(name, spec))
    }

    /// The path of `name` in the folder, as a string (for an argument).
    pub fn str(&self, name: &str) -> String {
        self.0.join(name).to_str().expect("a UTF-8 path").to_owned()
    }
}

impl Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for Scratch {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<OsStr> for Scratch {
    fn as_ref(&self) -> &OsStr {
        self.0.as_os_str()
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept {} for inspection", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Writes `text` to `path`; returns the path as a string (for an argument).
pub fn write(path: &Path, text: &str) -> String {
    std::fs::write(path, text).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
    path.to_str().expect("a UTF-8 path").to_string()
}

/// Checks that `actual` is the golden file at `path`, byte for byte; panics with the
/// lines that differ and `update`, the command that rewrites the golden files. With
/// `UPDATE_GOLDEN=1` it writes `actual` there instead, for a review of the diff.
pub fn check_golden(path: &Path, actual: &str, update: &str) {
    if std::env::var("UPDATE_GOLDEN").as_deref() == Ok("1") {
        std::fs::create_dir_all(path.parent().expect("a golden file's folder")).expect("the golden folder");
        write(path, actual);
        eprintln!("updated {}", path.display());
        return;
    }
    let expected = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e} (create it with UPDATE_GOLDEN=1)", path.display()));
    if expected != actual {
        panic!(
            "{} differs from what the test made (- golden, + made):\n{}\nIf the change is intended: {update}",
            path.display(),
            diff(&expected, actual)
        );
    }
}

/// A line-by-line report of how `actual` differs from `expected`.
fn diff(expected: &str, actual: &str) -> String {
    let (e, a): (Vec<&str>, Vec<&str>) = (expected.lines().collect(), actual.lines().collect());
    let mut out = String::new();
    for i in 0..e.len().max(a.len()) {
        match (e.get(i), a.get(i)) {
            (Some(x), Some(y)) if x == y => {}
            (x, y) => {
                out.push_str(&format!("line {}:\n", i + 1));
                if let Some(x) = x {
                    out.push_str(&format!("  - {x}\n"));
                }
                if let Some(y) = y {
                    out.push_str(&format!("  + {y}\n"));
                }
            }
        }
    }
    if out.is_empty() {
        out.push_str("(the lines are equal: the difference is in line endings or a final newline)\n");
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn diff_reports_changed_lines() {
        let d = super::diff("a\nb\nc\n", "a\nB\nc\nd\n");
        assert_eq!(d, "line 2:\n  - b\n  + B\nline 4:\n  + d\n");
    }
}
