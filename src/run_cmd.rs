//! `derom run`.

use clap::Args;

/// Arguments of `derom run`.
#[derive(Args)]
pub struct RunArgs {}

/// Run `derom run`.
pub fn run(_a: RunArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented")
}
