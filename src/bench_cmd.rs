//! `derom bench`.

use clap::Args;

/// Arguments of `derom bench`.
#[derive(Args)]
pub struct BenchArgs {}

/// Run `derom bench`.
pub fn run(_a: BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented")
}
