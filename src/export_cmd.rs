//! `derom export`.

use clap::Args;

/// Arguments of `derom export`.
#[derive(Args)]
pub struct ExportArgs {}

/// Run `derom export`.
pub fn run(_a: ExportArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented")
}
