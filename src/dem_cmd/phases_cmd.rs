//! `derom dem phases DATASET... -o TABLE.toml`: the slow-stay table of the PBM's reservoirs
//! (`pbm::phases`) from the stay lengths of datasets of format version 3 and later.
//!
//! Per settled segment (`derom dem levels`: ±`tolerance` over the last `drift_window_s`),
//! the stays that ended in its last `drift_window_s` are fitted per cell (`dem::phases`:
//! the share `w` of the cell's count in the exponential tail from `tail_from_s` on, and the
//! tail's mean `T`). One level per segment, by rpm; two segments within 0.5 rpm keep the
//! later one. The table is written atomically, with its source (datasets, windows, fit
//! settings) in it.

use std::path::PathBuf;

use anyhow::Context;

/// Arguments of `derom dem phases`.
#[derive(clap::Args)]
pub struct PhasesArgs {
    /// Datasets (`.drds`, format version 3 or 4: stay lengths recorded).
    #[arg(required = true, value_name = "DATASET.drds")]
    pub datasets: Vec<PathBuf>,
    /// Output table (TOML; `[pbm] stay_phases` of a scenario).
    #[arg(short = 'o', long = "output", value_name = "TABLE.toml")]
    pub output: PathBuf,
    /// Window at the end of each segment: its drift decides whether it settled, and its
    /// stays are fitted (s).
    #[arg(long, default_value_t = 15.0)]
    pub drift_window_s: f64,
    /// A segment is settled when its |drift| is at most this (fraction).
    #[arg(long, default_value_t = 0.02)]
    pub tolerance: f64,
    /// Stays this long or longer are the slow phase's (s).
    #[arg(long, default_value_t = dem::phases::PhaseFit::default().tail_from_s)]
    pub tail_from_s: f64,
    /// Fewest stays in the tail for a cell to have a slow phase.
    #[arg(long, default_value_t = dem::phases::PhaseFit::default().min_tail_stays)]
    pub min_tail_stays: u64,
    /// Least ratio of the tail's share to a geometric stay's of the same mean.
    #[arg(long, default_value_t = dem::phases::PhaseFit::default().min_excess)]
    pub min_excess: f64,
}

/// Run `derom dem phases`.
pub fn run(a: PhasesArgs) -> anyhow::Result<()> {
    for (v, what) in [
        (a.drift_window_s, "--drift-window-s"),
        (a.tail_from_s, "--tail-from-s"),
        (a.min_excess, "--min-excess"),
    ] {
        if !(v.is_finite() && v > 0.0) {
            anyhow::bail!("{what} {v}: must be finite and > 0");
        }
    }
    let fit = dem::phases::PhaseFit {
        tail_from_s: a.tail_from_s,
        min_tail_stays: a.min_tail_stays,
        min_excess: a.min_excess,
    };
    let mut levels: Vec<pbm::phases::PhaseLevel> = Vec::new();
    let mut dims = None;
    let mut rows = Vec::new();
    for path in &a.datasets {
        let ds = dem::Dataset::read(path)
            .with_context(|| format!("reading dataset {}", path.display()))?;
        if !ds.stays_recorded() {
            anyhow::bail!(
                "{}: no stay lengths recorded (dataset format versions 3 and 4 have them)",
                path.display()
            );
        }
        let m = &ds.mesh;
        let d = [m.nx, m.ny, m.nz];
        if *dims.get_or_insert(d) != d {
            anyhow::bail!(
                "{}: mesh {d:?} differs from the first dataset's",
                path.display()
            );
        }
        let tr = ds.transport.as_ref().context("no transport counts")?;
        let dt = ds.sample_interval_s;
        let n_drift = ((a.drift_window_s / dt).round() as usize).max(3);
        let totals: Vec<f64> = (0..ds.n_samples()).map(|k| ds.holdup(k)).collect();
        for s in ds.segments() {
            let settled = crate::dem_cmd::levels_cmd::drift(&totals[s.start..s.end], n_drift)
                .is_some_and(|d| d.abs() <= a.tolerance);
            if !settled {
                continue;
            }
            let t1 = ds.samples[s.end - 1].t_s;
            let window: Vec<&dem::dataset::SampleTransport> = (s.start..s.end)
                .filter(|&k| ds.samples[k].t_s > t1 - a.drift_window_s)
                .filter_map(|k| tr.get(k))
                .collect();
            let Some(tally) = dem::phases::StayTally::new(&window) else {
                continue;
            };
            let fits = tally.fit(&fit);
            for f in &fits {
                let (i, j, k) = m.coords(f.cell);
                rows.push(format!(
                    "| {} | {:.1} | ({i}, {j}, {k}) | {} | {} | {:.3} | {:.4} | {:.2} | {:.3} |",
                    ds.campaigns[s.campaign as usize].name,
                    s.rpm,
                    f.stays.0,
                    f.stays.1,
                    f.mean_all_s,
                    f.stay_share,
                    f.mean_stay_s,
                    f.share
                ));
            }
            let level = pbm::phases::PhaseLevel {
                rpm: s.rpm,
                cells: fits
                    .iter()
                    .map(|f| {
                        let (i, j, k) = m.coords(f.cell);
                        pbm::phases::SlowCell {
                            cell: [i, j, k],
                            share: f.share,
                            mean_stay_s: f.mean_stay_s,
                        }
                    })
                    .collect(),
            };
            levels.retain(|l| (l.rpm - level.rpm).abs() > 0.5);
            levels.push(level);
        }
    }
    if levels.is_empty() {
        anyhow::bail!("no settled segment with stays in the given datasets");
    }
    levels.sort_by(|x, y| x.rpm.total_cmp(&y.rpm));
    let names: Vec<String> = a.datasets.iter().map(|p| p.display().to_string()).collect();
    let table = pbm::phases::StayPhases {
        source: format!(
            "derom dem phases {}: settled segments (±{} % over the last {} s), the stays ended \
             in that window; tail from {} s, at least {} tail stays and {}× a geometric stay's \
             tail",
            names.join(" "),
            100.0 * a.tolerance,
            a.drift_window_s,
            a.tail_from_s,
            a.min_tail_stays,
            a.min_excess
        ),
        levels,
    };
    table
        .validate(dims.unwrap_or([0; 3]))
        .context("the fitted table")?;
    let text = toml::to_string(&table).context("writing the table as TOML")?;
    dem::io::write_atomic(&a.output, |w| w.write_all(text.as_bytes()))
        .with_context(|| format!("writing {}", a.output.display()))?;
    println!(
        "| campaign | rpm | cell | stays ended | in the tail | mean stay (s) | p | T (s) | w |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        println!("{r}");
    }
    println!(
        "\n{} levels written to {}",
        table.levels.len(),
        a.output.display()
    );
    Ok(())
}
