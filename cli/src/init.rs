//! `meander init SPEC --dir D [--extend]`: creates a campaign folder, or checks or
//! extends an existing one ([`coordinator::campaign`]).
//!
//! It parses and prints: making, checking and extending the folder is
//! `coordinator::campaign`'s.

use crate::output::outln;
use anyhow::Result;
use coordinator::campaign;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct InitArgs {
    /// The campaign spec (TOML).
    pub spec: PathBuf,
    /// The campaign folder to create (or check, or extend).
    #[arg(short, long, env = "MEANDER_DIR")]
    pub dir: PathBuf,
    /// Allow adding seeds or grid points to an existing campaign.
    #[arg(long)]
    pub extend: bool,
}

pub fn run(a: InitArgs) -> Result<()> {
    let spec = campaign::read_spec(&a.spec)?;
    let rt = coordinator::access::runtime()?;
    let msg = rt.block_on(campaign::init(&spec, &a.dir, a.extend))?;
    outln!("{msg}");
    Ok(())
}
