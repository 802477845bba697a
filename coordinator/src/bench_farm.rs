//! `meander bench-farm`: load test (filled in below).

#[derive(clap::Args, Debug)]
pub struct BenchFarmArgs {}

pub fn run(_a: BenchFarmArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet")
}
