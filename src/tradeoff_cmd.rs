//! `derom tradeoff`.

use clap::Args;

/// Arguments of `derom tradeoff`.
#[derive(Args)]
pub struct TradeoffArgs {}

/// Run `derom tradeoff`.
pub fn run(_a: TradeoffArgs) -> anyhow::Result<()> {
    anyhow::bail!("not implemented")
}
