//! # support
//!
//! What the end-to-end tests share: running the binaries under test, waiting for them
//! and stopping them however a test ends ([`process`]); scratch folders and golden
//! files ([`files`]); campaigns made, read and looked into ([`campaign`]); and a real
//! `meander serve` with a tiny blocking HTTP/1.1 client, which can send malformed
//! requests too ([`coordinator`]). Everything is re-exported here: `use support::*`.
//! It holds no test of the binaries itself and knows no test's expectations.
//!
//! ## What the tests need
//! - The binaries of the same build, `target/<profile>/meander` and `meander-worker`,
//!   beside the folder of the test programs ([`bin`]). `cargo test --workspace` builds
//!   them before any test runs; a test of one package does not, so build them first.
//! - SLURM: `slurm_e2e` here and `real_slurm` in the slurm crate run only with
//!   `MEANDER_SLURM_TESTS=1`, against the one-node SLURM that `.ci/slurm-up.sh` starts
//!   (as root); without it they say they are skipped and pass.
//! - Chromium: `report` renders index.html in headless Chromium when `chromium` is
//!   installed; with `MEANDER_REQUIRE_CHROMIUM` set, a missing one fails the test.
//! - QEMU: `cpu_check` runs the binaries on older CPUs under `qemu-x86_64` (package
//!   qemu-user) when it is installed; `MEANDER_REQUIRE_QEMU=1` makes a missing one a
//!   failure.
//! - python3 (stand-in workers and database edits in `farm` and `farm_e2e`), and root
//!   for `farm`'s read-only bind mount (a non-root user skips that part).
//!
//! `.ci/test`, as root, installs chromium, qemu-user and python3, starts the SLURM,
//! sets the three variables and runs every test, the ignored ones included.
//!
//! ## Running one test file (or one test)
//! ```text
//! cargo build --release --workspace --bins
//! cargo test --release -p tests --test farm_e2e
//! cargo test --release -p tests --test farm -- api_abuse --nocapture
//! MEANDER_SLURM_TESTS=1 cargo test --release -p tests --test slurm_e2e -- --nocapture
//! ```

pub mod campaign;
pub mod coordinator;
pub mod files;
pub mod process;

pub use campaign::*;
pub use coordinator::*;
pub use files::*;
/// For the signal numbers, in crates of tests that do not depend on libc.
pub use libc;
pub use process::*;

/// Whether the tests that need a real SLURM run: only with `MEANDER_SLURM_TESTS=1`
/// (`.ci/test` sets it after `.ci/slurm-up.sh`). Otherwise says that `test` is skipped.
pub fn slurm_tests_enabled(test: &str) -> bool {
    let on = std::env::var("MEANDER_SLURM_TESTS").as_deref() == Ok("1");
    if !on {
        eprintln!("skipping {test}: set MEANDER_SLURM_TESTS=1 with a SLURM running (.ci/slurm-up.sh)");
    }
    on
}
