//! `derom compare`.

use clap::Args;

/// Arguments of `derom compare`.
#[derive(Args)]
pub struct CompareArgs {}

/// Run `derom compare`.
pub fn run(_a: CompareArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented")
}
