//! Puts the git commit the binary is built from into `MEANDER_GIT_COMMIT` (for the
//! provenance of every document `meander` writes): `git rev-parse HEAD` where the
//! source is a git checkout and git is installed, else "unknown" (a tarball).
//! Rebuilt when HEAD moves.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    let text = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (out.status.success() && !text.is_empty()).then_some(text)
}

fn main() {
    let commit = git(&["rev-parse", "--short=12", "HEAD"]).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=MEANDER_GIT_COMMIT={commit}");
    // HEAD, the branch it names and packed refs: what moves at a commit or checkout.
    if let Some(dir) = git(&["rev-parse", "--git-dir"]) {
        let dir = std::path::Path::new(&dir);
        println!("cargo:rerun-if-changed={}", dir.join("HEAD").display());
        if let Some(common) = git(&["rev-parse", "--git-common-dir"]) {
            println!("cargo:rerun-if-changed={}", std::path::Path::new(&common).join("packed-refs").display());
            if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
                println!("cargo:rerun-if-changed={}", std::path::Path::new(&common).join(branch).display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
