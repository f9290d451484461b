//! `derom dem levels DATASET`: hold-up per constant-rpm segment and whether it settled.

use std::path::PathBuf;

use anyhow::Context;

/// Arguments of `derom dem levels`.
#[derive(clap::Args)]
pub struct LevelsArgs {
    /// Dataset (`.drds`).
    #[arg(value_name = "DATASET.drds")]
    pub dataset: PathBuf,
    /// Window of the mean hold-up at the end of each segment (s).
    #[arg(long, default_value_t = 10.0)]
    pub mean_window_s: f64,
    /// Window of the drift at the end of each segment (s): the mean over its last third
    /// against the mean over its first third (see [`drift`]).
    #[arg(long, default_value_t = 15.0)]
    pub drift_window_s: f64,
    /// A segment is settled when |drift| is at most this (fraction).
    #[arg(long, default_value_t = 0.02)]
    pub tolerance: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One segment's statistics.
#[derive(Debug, serde::Serialize)]
pub struct Level {
    /// Campaign name.
    pub campaign: String,
    /// Blade speed (rpm).
    pub rpm: f64,
    /// Duration of the segment (s).
    pub duration_s: f64,
    /// Mean particles in the mesh over the last `mean_window_s`.
    pub holdup_mean: f64,
    /// Relative drift over the last `drift_window_s` (see [`drift`]); `None` when the
    /// segment is shorter than the window.
    pub drift: Option<f64>,
    /// `|drift| ≤ tolerance`.
    pub settled: bool,
    /// The drift of the `drift_window_s` window that ends `drift_window_s` before the
    /// segment's end (see [`drift`]); `None` when the segment is shorter than twice the
    /// window.
    pub drift_before: Option<f64>,
    /// Settled over both windows: the level settled and was then held for at least
    /// `drift_window_s`.
    pub held: bool,
    /// How long before the segment's end its trailing window came within the tolerance and
    /// stayed there without a break (s; [`derom::compare::settled_span`]); `None` when it
    /// is not settled. Stricter than `held`: one noisy window breaks the span.
    pub settled_span_s: Option<f64>,
    /// Fewest and most outlet-slice cells holding more than the dataset's RSD threshold
    /// over the last `mean_window_s`.
    pub outlet_cells_above_threshold: (usize, usize),
    /// Mean over the last `mean_window_s` of the outlet slice's Eq. 8 RSD (cells above the
    /// dataset's RSD threshold), and of the RSD that binomial counting alone gives those
    /// cells at their mean fraction (`pbm::report::rsd_eq8_sampled_averaged` of a uniform
    /// field: for samples that average several frames, each cell's counting variance times
    /// its frame-average factor at the rate its particles leave it, from the measured
    /// moves); `None` where no sample has two such cells.
    pub outlet_rsd: Option<(f64, f64)>,
    /// Ages of the particles that left over the last `drift_window_s` (full blender; see
    /// [`dem::exit_ages`]); `None` without exits there.
    pub exit_ages: Option<dem::exit_ages::LevelAges>,
    /// The Markov chain of the measured moves over the same window ([`dem::chain`]; v2
    /// datasets), with `F` and the conditional moments at the exit ages' limit `A`; `None`
    /// without transport counts or when the window cannot form a chain.
    pub chain: Option<dem::chain::ChainAges>,
    /// The semi-Markov chain with the measured stay lengths over the same window
    /// ([`dem::chain::SemiMarkov`]; format version 3 and later), [`SEMI_MARKOV_PARTICLES`] particles.
    pub semi_markov: Option<dem::chain::SemiMarkovAges>,
}

/// Particles followed through the semi-Markov chain (seed 1): the standard error of its
/// `τ` is about 0.2 % of `σ`.
pub const SEMI_MARKOV_PARTICLES: usize = 200_000;

pub use derom::compare::drift;

/// Statistics of every segment of `ds`.
pub fn levels(ds: &dem::Dataset, a: &LevelsArgs) -> Vec<Level> {
    let dt = ds.sample_interval_s;
    let n_mean = ((a.mean_window_s / dt).round() as usize).max(1);
    let n_drift = ((a.drift_window_s / dt).round() as usize).max(3);
    let totals: Vec<f64> = (0..ds.n_samples()).map(|k| ds.holdup(k)).collect();
    let m = &ds.mesh;
    let outlet = m.nx.saturating_sub(1);
    let thr = ds.rsd_min_particles;
    ds.segments()
        .iter()
        .map(|s| {
            let h = &totals[s.start..s.end];
            let tail = &h[h.len().saturating_sub(n_mean)..];
            let cells: Vec<usize> = (s.end.saturating_sub(n_mean).max(s.start)..s.end)
                .map(|k| {
                    let c = ds.sample_cells(k);
                    (0..m.ny * m.nz)
                        .filter(|&j| c[outlet * m.ny * m.nz + j].total() > thr)
                        .count()
                })
                .collect();
            let per = m.ny * m.nz;
            let rsd: Vec<(f64, f64)> = (s.end.saturating_sub(n_mean).max(s.start)..s.end)
                .filter_map(|k| {
                    let c = ds.sample_cells(k);
                    let slice = c.get(outlet * per..(outlet + 1) * per)?;
                    let counts = || {
                        slice
                            .iter()
                            .map(|x| (f64::from(x.count[0]), f64::from(x.count[1])))
                    };
                    let dem = pbm::report::rsd_eq8(counts(), f64::from(thr))?;
                    // The mean fraction of the qualifying cells, given to every cell.
                    let (n1, n): (f64, f64) = counts()
                        .filter(|(a, b)| a + b > f64::from(thr))
                        .fold((0.0, 0.0), |(p, q), (a, b)| (p + a / (a + b), q + 1.0));
                    let cm = n1 / n;
                    // Samples that average several frames: each cell's counting variance
                    // shrinks by the frame-average factor at its measured exit rate.
                    let frames = ds
                        .averaging
                        .as_ref()
                        .and_then(|a| a.frames_per_sample.get(k).copied())
                        .unwrap_or(1);
                    let tr = ds.transport.as_ref().and_then(|t| t.get(k));
                    let phi = |j: usize| -> f64 {
                        match tr {
                            Some(t) if frames > 1 && t.intervals > 0 => {
                                let dt = t.duration_s / f64::from(t.intervals);
                                t.leave_rate_per_s(outlet * per + j).map_or(1.0, |r| {
                                    pbm::report::frame_average_factor(frames, dt, r)
                                })
                            }
                            _ => 1.0,
                        }
                    };
                    let uniform = counts()
                        .enumerate()
                        .map(|(j, (a, b))| (cm * (a + b), (1.0 - cm) * (a + b), phi(j)));
                    Some((
                        dem,
                        pbm::report::rsd_eq8_sampled_averaged(uniform, f64::from(thr))?,
                    ))
                })
                .collect();
            let outlet_rsd = (!rsd.is_empty()).then(|| {
                let k = rsd.len() as f64;
                (
                    rsd.iter().map(|x| x.0).sum::<f64>() / k,
                    rsd.iter().map(|x| x.1).sum::<f64>() / k,
                )
            });
            let within = |d: Option<f64>| d.is_some_and(|d| d.abs() <= a.tolerance);
            let d = drift(h, n_drift);
            let settled = within(d);
            let drift_before = h
                .len()
                .checked_sub(n_drift)
                .and_then(|n| drift(&h[..n], n_drift));
            let held = settled && within(drift_before);
            let settled_span_s =
                derom::compare::settled_span(h, n_drift, a.tolerance).map(|m| m as f64 * dt);
            let first = &ds.samples[s.start];
            let change_s = first.t_s - first.t_since_change_s;
            let t1 = ds.samples[s.end - 1].t_s;
            let exit_ages = ds.level_ages(s.campaign, change_s, t1, a.drift_window_s);
            let t0 = (t1 - a.drift_window_s).max(change_s);
            let window: Vec<&dem::dataset::SampleTransport> = ds
                .transport
                .as_ref()
                .map(|tr| {
                    (s.start..s.end)
                        .filter(|&k| ds.samples[k].t_s > t0)
                        .filter_map(|k| tr.get(k))
                        .collect()
                })
                .unwrap_or_default();
            let lim = exit_ages.as_ref().map(|e| e.limit_s);
            let moves = dem::chain::MoveChain::from_windows(&window).ok();
            let chain = moves
                .as_ref()
                .map(|c| c.exit_ages(Default::default(), lim.as_slice()));
            // Only for settled segments: it is the costly one (about 0.5 s a level).
            let semi_markov = moves
                .as_ref()
                .filter(|_| settled)
                .and_then(|c| dem::chain::SemiMarkov::from_chain(c, &window).ok())
                .and_then(|c| c.exit_ages(SEMI_MARKOV_PARTICLES, 1, 10_000_000, lim.as_slice()));
            Level {
                campaign: ds.campaigns[s.campaign as usize].name.clone(),
                rpm: s.rpm,
                duration_s: (s.end - s.start) as f64 * dt,
                holdup_mean: tail.iter().sum::<f64>() / tail.len().max(1) as f64,
                drift: d,
                settled,
                drift_before,
                held,
                settled_span_s,
                outlet_cells_above_threshold: (
                    cells.iter().copied().min().unwrap_or(0),
                    cells.iter().copied().max().unwrap_or(0),
                ),
                outlet_rsd,
                exit_ages,
                chain,
                semi_markov,
            }
        })
        .collect()
}

/// Run `derom dem levels`.
pub fn run(a: LevelsArgs) -> anyhow::Result<()> {
    let ds = dem::Dataset::read(&a.dataset)
        .with_context(|| format!("reading dataset {}", a.dataset.display()))?;
    let lv = levels(&ds, &a);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&lv)?);
        return Ok(());
    }
    println!(
        "| campaign | rpm | duration (s) | hold-up (mean of last {} s) | drift over last {} s | settled (±{} %) | drift over the {} s before | held (settled over both) | unbroken span (s) | outlet cells > {} | outlet-slice RSD / binomial alone |",
        a.mean_window_s,
        a.drift_window_s,
        a.tolerance * 100.0,
        a.drift_window_s,
        ds.rsd_min_particles
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let pct = |d: Option<f64>| d.map_or("–".into(), |d| format!("{:+.1} %", d * 100.0));
    for l in &lv {
        println!(
            "| {} | {:.2} | {:.1} | {:.0} | {} | {} | {} | {} | {} | {}–{} | {} |",
            l.campaign,
            l.rpm,
            l.duration_s,
            l.holdup_mean,
            pct(l.drift),
            if l.settled { "yes" } else { "no" },
            pct(l.drift_before),
            if l.held { "yes" } else { "no" },
            l.settled_span_s.map_or("–".into(), |t| format!("{t:.1}")),
            l.outlet_cells_above_threshold.0,
            l.outlet_cells_above_threshold.1,
            l.outlet_rsd
                .map_or("–".into(), |(d, b)| format!("{d:.3} / {b:.3}"))
        );
    }
    let rpms = |keep: fn(&Level) -> bool| -> Vec<String> {
        lv.iter()
            .filter(|l| keep(l))
            .map(|l| format!("{:.1}", l.rpm))
            .collect()
    };
    let (settled, held) = (rpms(|l| l.settled), rpms(|l| l.held));
    println!(
        "\n{} of {} segments settled: {} rpm; {} of them settled {} s before the end too (held): {} rpm",
        settled.len(),
        lv.len(),
        settled.join(", "),
        held.len(),
        a.drift_window_s,
        held.join(", ")
    );
    if lv.iter().any(|l| l.exit_ages.is_some()) {
        println!(
            "\nExit ages of the particles leaving over the last {} s of each settled segment \
             (A: time from the rpm change to that window; \"≤ A\": the exits younger than A, \
             which entered at the segment's rpm):\n",
            a.drift_window_s
        );
        println!(
            "| campaign | rpm | exits | τ (s) | σ²/τ² (± standard error) | p95 (s) | p99 (s) | longest (s) | A (s) | share ≤ A | τ ≤ A (s) | σ²/τ² ≤ A |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
        for l in lv.iter().filter(|l| l.settled) {
            let Some(e) = &l.exit_ages else { continue };
            let (tw, sw) = e.within.as_ref().map_or(("–".into(), "–".into()), |w| {
                (format!("{:.2}", w.mean_s), format!("{:.3}", w.sigma2_theta))
            });
            println!(
                "| {} | {:.2} | {} | {:.2} | {:.3} ± {:.3} | {:.2} | {:.2} | {:.1} | {:.1} | {:.3} | {tw} | {sw} |",
                l.campaign,
                l.rpm,
                e.all.n,
                e.all.mean_s,
                e.all.sigma2_theta,
                e.all.sigma2_theta_se,
                e.all.p95_s,
                e.all.p99_s,
                e.all.max_s,
                e.limit_s,
                e.share_within
            );
        }
    }
    if lv.iter().any(|l| l.settled && l.chain.is_some()) {
        println!(
            "\nThe chain of the measured moves over the same windows (dem::chain: Markov, and \
             semi-Markov with the measured stay lengths where the dataset has them), beside \
             the DEM:\n"
        );
        println!(
            "| campaign | rpm | hold-up: DEM / Markov / semi | τ (s): DEM / Markov / semi | σ²/τ²: DEM / Markov / semi | p95 (s): DEM / Markov / semi | p99 (s): DEM / Markov / semi | σ²/τ² ≤ A: DEM / Markov / semi |"
        );
        println!("|---|---|---|---|---|---|---|---|");
        let f = |x: Option<f64>, d: usize| x.map_or("–".to_string(), |v| format!("{v:.d$}"));
        for l in lv.iter().filter(|l| l.settled) {
            let (Some(e), Some(c)) = (&l.exit_ages, &l.chain) else {
                continue;
            };
            let sm = l.semi_markov.as_ref();
            let smw = sm.and_then(|m| m.within.first().cloned().flatten());
            println!(
                "| {} | {:.2} | {:.0} / {:.0} / {} | {:.2} / {:.2} / {} | {:.3} / {:.3} / {} | {:.2} / {:.2} / {} | {:.2} / {:.2} / {} | {} / {} / {} |",
                l.campaign,
                l.rpm,
                l.holdup_mean,
                c.holdup,
                f(sm.map(|m| m.holdup), 0),
                e.all.mean_s,
                c.mean_s,
                f(sm.map(|m| m.ages.mean_s), 2),
                e.all.sigma2_theta,
                c.sigma2_theta,
                f(sm.map(|m| m.ages.sigma2_theta), 3),
                e.all.p95_s,
                c.p95_s,
                f(sm.map(|m| m.ages.p95_s), 2),
                e.all.p99_s,
                c.p99_s,
                f(sm.map(|m| m.ages.p99_s), 2),
                f(e.within.as_ref().map(|x| x.sigma2_theta), 3),
                f(c.within.first().copied().flatten().map(|x| x.1), 3),
                f(smw.map(|x| x.sigma2_theta), 3),
            );
        }
    }
    Ok(())
}
