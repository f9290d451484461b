//! `derom dem geometry` and `derom dem schedule`.

/// Arguments of `derom dem geometry`.
#[derive(clap::Args)]
pub struct GeometryArgs {}

/// Arguments of `derom dem schedule`.
#[derive(clap::Args)]
pub struct ScheduleArgs {}

/// Run `derom dem geometry`.
pub fn run_geometry(_a: GeometryArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet implemented")
}

/// Run `derom dem schedule`.
pub fn run_schedule(_a: ScheduleArgs) -> anyhow::Result<()> {
    anyhow::bail!("not yet implemented")
}
