//! The binaries on CPUs older and newer than the build targets, run for real under
//! QEMU's user-mode emulator (`qemu-x86_64 -cpu MODEL`): on one without the
//! extensions the build uses they refuse with the one line that says how to rebuild
//! (exit 1: the command line is not at fault, this CPU is), instead of dying of SIGILL; on one with them they run. Skipped without
//! `qemu-x86_64` unless `MEANDER_REQUIRE_QEMU=1` (`.ci/test` installs it as root).
#![cfg(target_arch = "x86_64")]

use std::path::PathBuf;
use std::process::Command;

fn qemu() -> Option<&'static str> {
    let found = Command::new("qemu-x86_64").arg("--version").output().is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var("MEANDER_REQUIRE_QEMU").as_deref() != Ok("1"),
            "MEANDER_REQUIRE_QEMU=1 but qemu-x86_64 is not installed (apt-get install qemu-user)"
        );
        eprintln!("skipped: qemu-x86_64 is not installed");
        return None;
    }
    Some("qemu-x86_64")
}

fn binaries() -> [(PathBuf, &'static str); 2] {
    ["meander", "meander-worker"].map(|name| (support::bin(name), name))
}

/// Runs `binary --version` on an emulated CPU: (exit code, or -signal; stderr).
fn version_on(qemu: &str, cpu: &str, binary: &PathBuf) -> (i32, String) {
    use std::os::unix::process::ExitStatusExt;
    let out = Command::new(qemu).args(["-cpu", cpu]).arg(binary).arg("--version").output().unwrap();
    let code = out.status.code().unwrap_or_else(|| -out.status.signal().unwrap_or(0));
    (code, String::from_utf8_lossy(&out.stderr).into_owned())
}

/// What this test can expect of the build it tests: the workspace's own (x86-64-v3),
/// or a baseline one (RUSTFLAGS="-C target-cpu=x86-64", which `.ci/run` falls back
/// to on an older CPU). Builds for other CPUs are not the emulated models' business.
fn build_kind() -> Option<&'static str> {
    let level = sim_core::cpu::build_level();
    if level == "x86-64-v3" || level == "x86-64" {
        Some(level)
    } else {
        eprintln!("skipped: a build for {level}, neither x86-64-v3 nor baseline x86-64");
        None
    }
}

#[test]
fn on_a_cpu_without_the_builds_extensions_the_binaries_refuse_in_one_line() {
    let Some(qemu) = qemu() else { return };
    let Some(kind) = build_kind() else { return };
    // QEMU's generic x86-64 (SSE2 only); Nehalem (2008: SSE4.2, POPCNT, no AVX);
    // Sandy Bridge (2011: AVX, but neither AVX2 nor FMA nor BMI).
    for ((binary, name), cpu) in
        binaries().into_iter().flat_map(|b| ["qemu64", "Nehalem", "SandyBridge"].map(|c| (b.clone(), c)))
    {
        let (code, stderr) = version_on(qemu, cpu, &binary);
        let refusals: Vec<&str> = stderr.lines().filter(|l| l.starts_with(name)).collect();
        if kind == "x86-64-v3" {
            assert_eq!(code, 1, "{name} on {cpu}: exit {code} (a negative one is the signal), stderr:\n{stderr}");
            assert_eq!(refusals.len(), 1, "{name} on {cpu}: not one refusal line:\n{stderr}");
            for needed in ["x86-64-v3", "RUSTFLAGS=\"-C target-cpu=x86-64\" cargo build --release --workspace"] {
                assert!(refusals[0].contains(needed), "{name}'s refusal does not say {needed}: {}", refusals[0]);
            }
        } else {
            assert_eq!(code, 0, "{name} (a baseline build) on {cpu}: exit {code}:\n{stderr}");
        }
    }
}

#[test]
fn on_a_cpu_with_the_builds_extensions_the_binaries_run() {
    let Some(qemu) = qemu() else { return };
    if build_kind().is_none() {
        return;
    }
    // Haswell (2013): the first x86-64-v3 CPU.
    for (binary, name) in binaries() {
        let (code, stderr) = version_on(qemu, "Haswell", &binary);
        assert_eq!(code, 0, "{name} on Haswell: exit {code}:\n{stderr}");
    }
}
