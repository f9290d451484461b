//! `derom dem stays DATASET --from-s T0 --to-s T1`: how long particles stay in each cell
//! (dataset format version 3 and later), against the geometric stays a cell-level rate implies.
//!
//! Over the samples with `T0 < t ≤ T1`, per cell: the mean count `N̄`, the stays that ended
//! (censored ones left out), the mean stay `Δ · Σ_intervals N / ended` (s), and the share of
//! stays at least 8, 32, 128 and 512 frame intervals long (the lower edges of half-octave
//! bins 6, 10, 14 and 18, so the shares are exact). Beside them, the share of 128 or more
//! that a geometric stay of the same mean `m` (intervals) gives: `(1 − 1/m)^127`.

use std::path::PathBuf;

use anyhow::Context;
use dem::dataset::CENSORED_BIN;

/// Arguments of `derom dem stays`.
#[derive(clap::Args)]
pub struct StaysArgs {
    /// Dataset (`.drds`, format version 3 or 4).
    #[arg(value_name = "DATASET.drds")]
    pub dataset: PathBuf,
    /// Samples after this time (s).
    #[arg(long)]
    pub from_s: f64,
    /// Samples up to this time (s).
    #[arg(long)]
    pub to_s: f64,
    /// Cells with at least this many stays ended are listed.
    #[arg(long, default_value_t = 100)]
    pub min_stays: u64,
    /// List this many cells, the longest-tailed first (share of stays ≥ 128 intervals).
    #[arg(long, default_value_t = 10)]
    pub top: usize,
}

/// Lower edges (frame intervals) of the reported bins.
const EDGES: [u32; 4] = [8, 32, 128, 512];

/// Run `derom dem stays`.
pub fn run(a: StaysArgs) -> anyhow::Result<()> {
    let ds = dem::Dataset::read(&a.dataset)
        .with_context(|| format!("reading dataset {}", a.dataset.display()))?;
    if !ds.stays_recorded() {
        anyhow::bail!(
            "{}: no stay lengths recorded (dataset format versions 3 and 4 have them)",
            a.dataset.display()
        );
    }
    let tr = ds.transport.as_ref().context("no transport counts")?;
    let n = ds.n_cells();
    let (mut ended, mut intervals_in) = (vec![0u64; n], vec![0.0f64; n]);
    let mut beyond = vec![[0u64; 4]; n];
    let (mut iv, mut dur, mut samples) = (0u64, 0.0, 0usize);
    for (s, t) in tr.iter().enumerate() {
        let ts = ds.samples[s].t_s;
        if ts <= a.from_s || ts > a.to_s {
            continue;
        }
        samples += 1;
        iv += u64::from(t.intervals);
        dur += t.duration_s;
        for (p, src) in t.source.iter().enumerate() {
            intervals_in[p] += f64::from(*src) * f64::from(t.intervals);
        }
        for st in t.stays.iter().flatten() {
            let p = st.cell as usize;
            if st.bin == CENSORED_BIN || p >= n {
                continue;
            }
            ended[p] += u64::from(st.count);
            let lo = dem::dataset::stay_bin_range(st.bin).map_or(0, |r| r.0);
            for (k, &e) in EDGES.iter().enumerate() {
                if lo >= e {
                    beyond[p][k] += u64::from(st.count);
                }
            }
        }
    }
    if iv == 0 {
        anyhow::bail!("no samples with {} < t <= {} s", a.from_s, a.to_s);
    }
    let dt = dur / iv as f64;
    let mut rows: Vec<usize> = (0..n).filter(|&p| ended[p] >= a.min_stays).collect();
    let share = |p: usize, k: usize| beyond[p][k] as f64 / ended[p] as f64;
    rows.sort_by(|&x, &y| share(y, 2).total_cmp(&share(x, 2)));
    rows.truncate(a.top);
    println!(
        "{samples} samples in ({}, {}] s, frame interval {:.4} s; stays by length in the cells \
         with the longest tails:\n",
        a.from_s, a.to_s, dt
    );
    println!(
        "| cell (i, j, k) | N̄ | stays ended | mean stay (s) | ≥ {:.2} s | ≥ {:.2} s | ≥ {:.2} s | ≥ {:.2} s | geometric ≥ {:.2} s |",
        8.0 * dt,
        32.0 * dt,
        128.0 * dt,
        512.0 * dt,
        128.0 * dt
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for p in rows {
        let (i, j, k) = ds.mesh.coords(p);
        let m = intervals_in[p] / ended[p] as f64;
        let geo = if m > 1.0 {
            (1.0 - 1.0 / m).powi(127)
        } else {
            0.0
        };
        let pct = |x: f64| format!("{:.2} %", 100.0 * x);
        println!(
            "| ({i}, {j}, {k}) | {:.1} | {} | {:.3} | {} | {} | {} | {} | {} |",
            intervals_in[p] / iv as f64,
            ended[p],
            m * dt,
            pct(share(p, 0)),
            pct(share(p, 1)),
            pct(share(p, 2)),
            pct(share(p, 3)),
            pct(geo)
        );
    }
    Ok(())
}
