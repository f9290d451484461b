//! `derom dem ingest`.

/// Arguments of `derom dem ingest`.
#[derive(clap::Args)]
pub struct IngestArgs {}

/// Run `derom dem ingest`.
pub fn run(_a: IngestArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet implemented")
}
