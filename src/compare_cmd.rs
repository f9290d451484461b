//! `derom compare DATASET`: the ROM against the stored DEM, on a constant-rpm segment held
//! out of the fit — the seed paper's Figs. 4, 5 and 10 (u per axial slice, DEM beside ROM,
//! at a snapshot after an rpm change), Figs. 6 and 9 (RSD against time, DEM, Kriging and
//! PLS) and Fig. 7 (PLS weights); for the full blender also the PBM driven by that ROM over
//! the held-out segment's campaign, against the DEM's hold-up, outflow and outlet RSD.
//!
//! DEM fields are the raw cell means of the dataset (cells with fewer than the mask
//! threshold of particles are grey); errors are over the ROM's active cells and the
//! unmasked entries only.

use std::path::PathBuf;

use anyhow::{bail, Context};
use clap::Args;
use dem::Dataset;
use field::{Query, VelocityField};
use rom::model::{InputSet, RomParams};
use serde_json::json;

use crate::output::Staged;
use crate::plot::{self, LinePlot, Panel, PanelGrid, Series};

/// Arguments of `derom compare`.
#[derive(Args)]
pub struct CompareArgs {
    /// Dataset (`.drds`).
    pub dataset: PathBuf,
    /// Snapshot `SEGMENT:T`: segment index (0-based, as listed) and time since its rpm
    /// change (s). Default: the held-out segment at 1 s.
    #[arg(long)]
    pub at: Option<String>,
    /// Segment to hold out of the fit (default: the `--at` segment, or the middle one).
    #[arg(long)]
    pub holdout: Option<usize>,
    /// Kriging inputs.
    #[arg(long, default_value = "history", value_parser = ["paper", "history"])]
    pub inputs: String,
    /// Fraction of training samples in which a cell must be unmasked to be active.
    #[arg(long, default_value_t = 0.5)]
    pub active_fraction: f64,
    /// Output folder (default `out/compare-<dataset>/`).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Print `compare.json` on stdout.
    #[arg(long)]
    pub json: bool,
}

fn parse_at(s: &str) -> anyhow::Result<(usize, f64)> {
    let (a, b) = s
        .split_once(':')
        .with_context(|| format!("--at {s:?}: expected SEGMENT:T, e.g. 5:1.0"))?;
    let seg = a
        .trim()
        .parse()
        .with_context(|| format!("--at {s:?}: segment {a:?} is not an index"))?;
    let t: f64 = b
        .trim()
        .parse()
        .with_context(|| format!("--at {s:?}: time {b:?} is not a number"))?;
    if !(t.is_finite() && t >= 0.0) {
        bail!("--at {s:?}: time must be >= 0");
    }
    Ok((seg, t))
}

fn rmse(v: &[(f64, f64)]) -> Option<f64> {
    (!v.is_empty())
        .then(|| (v.iter().map(|(a, b)| (a - b).powi(2)).sum::<f64>() / v.len() as f64).sqrt())
}

/// Run `derom compare`.
pub fn run(a: CompareArgs) -> anyhow::Result<()> {
    if !(a.active_fraction.is_finite() && a.active_fraction > 0.0 && a.active_fraction <= 1.0) {
        bail!(
            "--active-fraction {}: must lie in (0, 1]",
            a.active_fraction
        );
    }
    let at = a.at.as_deref().map(parse_at).transpose()?;
    let ds = Dataset::read(&a.dataset)
        .with_context(|| format!("reading dataset {}", a.dataset.display()))?;
    let segs = ds.segments();
    if let Some((k, _)) = at {
        if k >= segs.len() {
            bail!(
                "--at {k}: {} has segments 0..{}",
                a.dataset.display(),
                segs.len()
            );
        }
    }
    let hold = a.holdout.or(at.map(|x| x.0)).unwrap_or(segs.len() / 2);
    if hold >= segs.len() {
        bail!(
            "--holdout {hold}: {} has segments 0..{}",
            a.dataset.display(),
            segs.len()
        );
    }
    let (snap_seg, snap_t) = at.unwrap_or((hold, 1.0));
    let seg = &segs[hold];
    let rows: Vec<usize> = (0..ds.n_samples())
        .filter(|&s| s < seg.start || s >= seg.end)
        .collect();
    let params = RomParams {
        inputs: if a.inputs == "paper" {
            InputSet::Paper
        } else {
            InputSet::History
        },
        active_fraction: a.active_fraction,
        allow_extrapolation: true,
        ..RomParams::default()
    };
    let rom = params
        .fit(&ds, Some(&rows))
        .with_context(|| format!("fitting without segment {hold}"))?;
    let out_dir = a
        .output
        .clone()
        .unwrap_or_else(|| PathBuf::from("out").join(format!("compare-{}", ds.name)));
    let staged = Staged::new(&out_dir)?;
    let mesh = ds.mesh.clone();
    let n = mesh.n_cells();
    let mut pred = rom.predictor();
    let mut u = vec![0.0; 3 * n];
    let query = |s: usize| {
        let m = &ds.samples[s];
        Query {
            prev_rpm: m.prev_rpm,
            rpm: m.rpm,
            t_since_change_s: m.t_since_change_s,
        }
    };

    // Errors and RSD over the held-out segment.
    let mut pairs = vec![Vec::new(); 3];
    let mut t_axis = Vec::new();
    let (mut rsd_dem, mut rsd_krig, mut rsd_pls) = (Vec::new(), Vec::new(), Vec::new());
    let dem_rsd = ds.rsd_series(ds.rsd_min_particles);
    #[allow(clippy::needless_range_loop)]
    for s in seg.start..seg.end {
        pred.predict_into(query(s), &mut u)?;
        let cells = ds.sample_cells(s);
        for &c in &rom.active {
            if cells[c].total() >= ds.mask_min_particles {
                for k in 0..3 {
                    pairs[k].push((u[k * n + c], f64::from(cells[c].mean_u[k])));
                }
            }
        }
        t_axis.push(ds.samples[s].t_since_change_s);
        rsd_dem.push(dem_rsd.get(s).copied().flatten().unwrap_or(f64::NAN));
        rsd_krig.push(pred.rsd(query(s))?.unwrap_or(f64::NAN));
        rsd_pls.push(rom.rsd_from_scores(pred.scores()).unwrap_or(f64::NAN));
    }
    let rsd_pairs = |p: &[f64]| -> Vec<(f64, f64)> {
        p.iter()
            .zip(&rsd_dem)
            .filter(|(a, b)| a.is_finite() && b.is_finite())
            .map(|(a, b)| (*a, *b))
            .collect()
    };
    plot::line_plot(
        &staged.path().join("rsd_holdout.png"),
        &LinePlot {
            title: &format!(
                "RSD over held-out segment {hold} ({} -> {} rpm)",
                seg.prev_rpm, seg.rpm
            ),
            x_label: "time since the rpm change (s)",
            y_label: "RSD, Eq. 8 (-)",
            series: vec![
                Series {
                    label: "DEM",
                    x: &t_axis,
                    y: &rsd_dem,
                    dashed: false,
                },
                Series {
                    label: "ROM, Kriging",
                    x: &t_axis,
                    y: &rsd_krig,
                    dashed: true,
                },
                Series {
                    label: "ROM, PLS (Eq. 9)",
                    x: &t_axis,
                    y: &rsd_pls,
                    dashed: true,
                },
            ],
            bands: vec![],
            log_x: false,
        },
    )?;

    // Snapshot contours.
    let ss = &segs[snap_seg];
    let dt = ds.sample_interval_s;
    let sample = (ss.start + (snap_t / dt).round() as usize).min(ss.end - 1);
    pred.predict_into(query(sample), &mut u)?;
    let cells = ds.sample_cells(sample);
    for (k, name) in ["u_x", "u_y", "u_z"].iter().enumerate() {
        let mut panels = Vec::new();
        for source in ["DEM", "ROM"] {
            for ix in 0..mesh.nx {
                let mut values = Vec::with_capacity(mesh.ny * mesh.nz);
                for iz in 0..mesh.nz {
                    for iy in 0..mesh.ny {
                        let c = mesh.index(ix, iy, iz);
                        values.push(match source {
                            "DEM" if cells[c].total() >= ds.mask_min_particles => {
                                f64::from(cells[c].mean_u[k])
                            }
                            "ROM" if pred.is_active(c) => u[k * n + c],
                            _ => f64::NAN,
                        });
                    }
                }
                panels.push(Panel {
                    title: format!("{source}, slice {}", ix + 1),
                    nx: mesh.ny,
                    ny: mesh.nz,
                    values,
                });
            }
        }
        plot::panel_grid(
            &staged.path().join(format!("snapshot_{}.png", name.replace('_', ""))),
            &PanelGrid {
                title: &format!(
                    "{name}: DEM (top) and ROM (bottom), segment {snap_seg} ({} -> {} rpm) at {:.1} s{}",
                    ss.prev_rpm,
                    ss.rpm,
                    ds.samples[sample].t_since_change_s,
                    if snap_seg == hold { ", held out" } else { "" }
                ),
                x_label: "y (cell)",
                y_label: "z (cell)",
                colour_label: &format!("{name} (m/s)"),
                panels,
                columns: mesh.nx,
                diverging: true,
            },
        )?;
    }

    // PLS weights (Fig. 7).
    let pls_json = rom
        .pls
        .as_ref()
        .map(|(pls, cols)| -> anyhow::Result<serde_json::Value> {
            let x: Vec<f64> = (1..=cols.len()).map(|j| j as f64).collect();
            let w: Vec<Vec<f64>> = (0..pls.weights.ncols())
                .map(|c| {
                    (0..pls.weights.nrows())
                        .map(|j| pls.weights[(j, c)])
                        .collect()
                })
                .collect();
            let labels: Vec<String> = (0..w.len())
                .map(|c| format!("latent component {}", c + 1))
                .collect();
            let names: Vec<String> = cols
                .iter()
                .map(|&(c, s)| format!("t_{}{}", ["x", "y", "z"][c], s + 1))
                .collect();
            plot::line_plot(
                &staged.path().join("pls_weights.png"),
                &LinePlot {
                    title: &format!("PLS weights on the leading scores: {}", names.join(", ")),
                    x_label: "regressor (1 = t_x1, 2 = t_x2, 3 = t_y1, ...)",
                    y_label: "weight (-)",
                    series: w
                        .iter()
                        .zip(&labels)
                        .map(|(y, l)| Series {
                            label: l,
                            x: &x,
                            y,
                            dashed: false,
                        })
                        .collect(),
                    bands: vec![],
                    log_x: false,
                },
            )?;
            Ok(json!({"regressors": names, "weights": w, "vip": pls.vip}))
        })
        .transpose()?;

    // Full blender: the PBM over the held-out segment's campaign.
    let pbm_json = if mesh.geometry == "full-blender" {
        let c = seg.campaign as usize;
        let (schedule, end) = crate::run_cmd::campaign_schedule(&ds, c)?;
        let feed = ds.campaigns[c]
            .feed
            .as_ref()
            .map(|f| pbm::schedule::Feed::constant(f.rate_per_s, f.material1_fraction))
            .context("the campaign records no feed")?;
        let p = pbm::PbmParams {
            compartments: pbm::mesh::CompartmentParams {
                mesh: None,
                housing_radius_m: dem::geometry::BlenderGeometry::pbm_housing_radius_m(
                    &ds.mesh.geometry,
                ),
                ..Default::default()
            },
            face_velocity: pbm::flux::FaceVelocity::Upwind,
            allow_extrapolation: true,
            reports: pbm::ReportRequest {
                outlet_rsd: true,
                ..Default::default()
            },
            ..Default::default()
        };
        let scen = pbm::Scenario {
            schedule,
            feed,
            t_end_s: end,
            initial_per_compartment: [0.0; 2],
        };
        let mut f = rom.predictor();
        let run = pbm::simulate(&mut f, &p, &scen)?;
        let digest = derom::compare::DemDigest::of(&ds);
        let dem = derom::compare::dem_series(&ds, &digest, c, p.reports.rsd_min_particles);
        let t_dem: Vec<f64> = dem.iter().map(|d| d.t_s).collect();
        let h_dem: Vec<f64> = dem.iter().map(|d| d.holdup).collect();
        let t_pbm: Vec<f64> = run.records.iter().map(|r| r.t_s).collect();
        let h_pbm: Vec<f64> = run
            .records
            .iter()
            .map(|r| r.holdup[0] + r.holdup[1])
            .collect();
        plot::line_plot(
            &staged.path().join("pbm_holdup.png"),
            &LinePlot {
                title: &format!(
                    "Hold-up over campaign {} (ROM fitted without segment {hold})",
                    ds.campaigns[c].name
                ),
                x_label: "time (s)",
                y_label: "hold-up (particles)",
                series: vec![
                    Series {
                        label: "DEM (particles in the mesh)",
                        x: &t_dem,
                        y: &h_dem,
                        dashed: false,
                    },
                    Series {
                        label: "PBM driven by the ROM",
                        x: &t_pbm,
                        y: &h_pbm,
                        dashed: true,
                    },
                ],
                bands: vec![],
                log_x: false,
            },
        )?;
        Some(derom::compare::compare_with_dem(
            &ds,
            &digest,
            c,
            &run,
            p.reports.rsd_min_particles,
        ))
    } else {
        None
    };

    let report = json!({
        "dataset": ds.name,
        "holdout_segment": {"index": hold, "prev_rpm": seg.prev_rpm, "rpm": seg.rpm, "samples": seg.end - seg.start},
        "snapshot": {"segment": snap_seg, "sample": sample, "t_since_change_s": ds.samples[sample].t_since_change_s},
        "rmse_m_per_s": {"u_x": rmse(&pairs[0]), "u_y": rmse(&pairs[1]), "u_z": rmse(&pairs[2])},
        "rsd_rmse": {"kriging": rmse(&rsd_pairs(&rsd_krig)), "pls": rmse(&rsd_pairs(&rsd_pls))},
        "pls": pls_json,
        "pbm_vs_dem": pbm_json,
        "active_fraction": a.active_fraction,
        "inputs": a.inputs,
    });
    staged.write("compare.json", serde_json::to_string_pretty(&report)?)?;
    let dir = staged.commit()?;
    if a.json {
        println!("{report}");
    } else {
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.4}"));
        println!(
            "{}: segment {hold} ({} -> {} rpm, {} samples) held out; RMSE u_x/u_y/u_z = {} / {} / {} m/s; RSD RMSE Kriging {}, PLS {}",
            ds.name,
            seg.prev_rpm,
            seg.rpm,
            seg.end - seg.start,
            f(rmse(&pairs[0])),
            f(rmse(&pairs[1])),
            f(rmse(&pairs[2])),
            f(rmse(&rsd_pairs(&rsd_krig))),
            f(rmse(&rsd_pairs(&rsd_pls))),
        );
        if let Some(p) = &report["pbm_vs_dem"].as_object() {
            println!(
                "PBM against DEM over {}: hold-up RMSE {} (DEM mean {})",
                p["campaign"], p["holdup_particles"]["rmse"], p["holdup_particles"]["dem_mean"]
            );
        }
        println!("wrote {}", dir.display());
    }
    Ok(())
}
