//! The PNG plots of `derom run`: time series, RTDs, uncertainty bands and ROM velocity
//! slices.

use anyhow::Context;
use field::VelocityField;
use pbm::schedule::FeedFraction;
use pbm::Run;

use super::summary::Bands;
use super::RunSpec;
use crate::output::Staged;
use crate::plot::{self, Band, LinePlot, Series};
use crate::rom_source::RomSource;

fn file_label(label: &str, multi: bool) -> String {
    if multi {
        format!(
            "-{}",
            label
                .chars()
                .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
                .collect::<String>()
        )
    } else {
        String::new()
    }
}

pub(super) fn plot_bands(
    staged: &Staged,
    label: &str,
    run: &Run,
    bands: &Bands,
    multi: bool,
) -> anyhow::Result<()> {
    let t = &bands.last().context("no times")?.2[0];
    let rt: Vec<f64> = run.records.iter().map(|r| r.t_s).collect();
    for (key, ylab, b) in &bands[..bands.len() - 1] {
        let mean: Vec<f64> = run
            .records
            .iter()
            .map(|r| match *key {
                "holdup" => r.holdup[0] + r.holdup[1],
                "outlet_fraction" => r.outlet_fraction.unwrap_or(f64::NAN),
                _ => r.outlet_rsd.unwrap_or(f64::NAN),
            })
            .collect();
        plot::line_plot(
            &staged
                .path()
                .join(format!("uncertainty_{key}{}.png", file_label(label, multi))),
            &LinePlot {
                title: &format!("{label}: Kriging uncertainty carried through the PBM"),
                x_label: "time (s)",
                y_label: ylab,
                series: vec![
                    Series {
                        label: "ROM mean field",
                        x: &rt,
                        y: &mean,
                        dashed: false,
                    },
                    Series {
                        label: "ensemble median",
                        x: t,
                        y: &b[1],
                        dashed: true,
                    },
                ],
                bands: vec![Band {
                    label: "ensemble 5-95 %",
                    x: t,
                    lo: &b[0],
                    hi: &b[2],
                }],
                log_x: false,
            },
        )?;
    }
    Ok(())
}

/// The PBM beside a DEM campaign over its own schedule (`compare_dem`): hold-up, outlet
/// fraction and the sampled outlet RSD against the DEM's series
/// ([`derom::compare::dem_series`]), one PNG each.
pub(super) fn plot_dem(
    staged: &Staged,
    label: &str,
    run: &Run,
    dem: &[derom::compare::DemPoint],
    multi: bool,
) -> anyhow::Result<()> {
    let rt: Vec<f64> = run.records.iter().map(|r| r.t_s).collect();
    let dt: Vec<f64> = dem.iter().map(|p| p.t_s).collect();
    let nan = f64::NAN;
    let panels: [(&str, &str, Vec<f64>, Vec<f64>); 3] = [
        (
            "holdup",
            "hold-up (particles)",
            run.records
                .iter()
                .map(|r| r.holdup[0] + r.holdup[1])
                .collect(),
            dem.iter().map(|p| p.holdup).collect(),
        ),
        (
            "outlet_fraction",
            "outlet material-1 fraction",
            run.records
                .iter()
                .map(|r| r.outlet_fraction.unwrap_or(nan))
                .collect(),
            dem.iter()
                .map(|p| p.outlet_fraction.unwrap_or(nan))
                .collect(),
        ),
        (
            "outlet_rsd",
            "outlet-slice Eq. 8 RSD (PBM: sampled)",
            run.records
                .iter()
                .map(|r| r.outlet_rsd_sampled.unwrap_or(nan))
                .collect(),
            dem.iter().map(|p| p.slice_rsd.unwrap_or(nan)).collect(),
        ),
    ];
    for (key, ylab, pbm_y, dem_y) in &panels {
        plot::line_plot(
            &staged
                .path()
                .join(format!("compare_dem_{key}{}.png", file_label(label, multi))),
            &LinePlot {
                title: &format!("{label}: the PBM beside the DEM"),
                x_label: "time (s)",
                y_label: ylab,
                series: vec![
                    Series {
                        label: "DEM",
                        x: &dt,
                        y: dem_y,
                        dashed: false,
                    },
                    Series {
                        label: "PBM",
                        x: &rt,
                        y: pbm_y,
                        dashed: true,
                    },
                ],
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    Ok(())
}

pub(super) fn plot_runs(
    staged: &Staged,
    runs: &[RunSpec],
    finished: &[Run],
    feed: &pbm::schedule::Feed,
) -> anyhow::Result<()> {
    let ts: Vec<Vec<f64>> = finished
        .iter()
        .map(|r| r.records.iter().map(|x| x.t_s).collect())
        .collect();
    let col = |f: &dyn Fn(&pbm::Record) -> f64| -> Vec<Vec<f64>> {
        finished
            .iter()
            .map(|r| r.records.iter().map(f).collect())
            .collect()
    };
    let hold = col(&|r| r.holdup[0] + r.holdup[1]);
    let flow = col(&|r| r.outlet_flow_per_s[0] + r.outlet_flow_per_s[1]);
    let frac = col(&|r| r.outlet_fraction.unwrap_or(f64::NAN));
    let feedf = col(&|r| r.feed_fraction);
    let rsd = col(&|r| r.outlet_rsd.unwrap_or(f64::NAN));
    let wrsd = col(&|r| r.outlet_window_rsd.unwrap_or(f64::NAN));
    let rpm = col(&|r| r.rpm);
    let series = |ys: &[Vec<f64>], suffix: &str| -> Vec<(String, usize)> {
        (0..ys.len())
            .map(|k| (format!("{}{suffix}", runs[k].label), k))
            .collect()
    };
    let simple = |name: &str, title: &str, ylab: &str, ys: &[Vec<f64>]| -> anyhow::Result<()> {
        let labels = series(ys, "");
        plot::line_plot(
            &staged.path().join(name),
            &LinePlot {
                title,
                x_label: "time (s)",
                y_label: ylab,
                series: labels
                    .iter()
                    .map(|(l, k)| Series {
                        label: l,
                        x: &ts[*k],
                        y: &ys[*k],
                        dashed: false,
                    })
                    .collect(),
                bands: vec![],
                log_x: false,
            },
        )
    };
    simple("holdup.png", "Hold-up", "hold-up (particles)", &hold)?;
    simple(
        "outlet_flow.png",
        "Outlet flow",
        "outlet flow (particles/s)",
        &flow,
    )?;
    simple("rpm.png", "Blade speed", "blade speed (rpm)", &rpm)?;
    {
        let mut s: Vec<Series> = Vec::new();
        let l1 = series(&frac, " outlet");
        let l2 = series(&feedf, " feed");
        // The feed first, so the (smoother) outlet is drawn over it.
        if !matches!(feed.fraction, FeedFraction::Constant(_)) {
            for (l, k) in &l2 {
                s.push(Series {
                    label: l,
                    x: &ts[*k],
                    y: &feedf[*k],
                    dashed: false,
                });
            }
        }
        for (l, k) in &l1 {
            s.push(Series {
                label: l,
                x: &ts[*k],
                y: &frac[*k],
                dashed: false,
            });
        }
        plot::line_plot(
            &staged.path().join("outlet_composition.png"),
            &LinePlot {
                title: "Outlet composition",
                x_label: "time (s)",
                y_label: "material-1 fraction (-)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    if finished.iter().any(|r| {
        r.records
            .iter()
            .any(|x| x.outlet_rsd.is_some() || x.outlet_window_rsd.is_some())
    }) {
        let l1 = series(&rsd, ": Eq. 8 over outlet compartments");
        let l2 = series(&wrsd, ": outlet stream, moving window");
        let mut s: Vec<Series> = Vec::new();
        for (l, k) in &l1 {
            s.push(Series {
                label: l,
                x: &ts[*k],
                y: &rsd[*k],
                dashed: false,
            });
        }
        for (l, k) in &l2 {
            if wrsd[*k].iter().any(|v| v.is_finite()) {
                s.push(Series {
                    label: l,
                    x: &ts[*k],
                    y: &wrsd[*k],
                    dashed: true,
                });
            }
        }
        plot::line_plot(
            &staged.path().join("outlet_rsd.png"),
            &LinePlot {
                title: "Outlet RSD",
                x_label: "time (s)",
                y_label: "RSD (-)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    let with_rtd: Vec<(usize, &pbm::Rtd)> = finished
        .iter()
        .enumerate()
        .filter_map(|(k, r)| r.rtd.as_ref().map(|x| (k, x)))
        .collect();
    if !with_rtd.is_empty() {
        let models: Vec<Vec<f64>> = with_rtd
            .iter()
            .map(|(_, r)| {
                r.age_s
                    .iter()
                    .map(|&s| {
                        r.peclet
                            .map_or(f64::NAN, |pe| pbm::rtd::dispersion_e(s, r.mean_s, pe))
                    })
                    .collect()
            })
            .collect();
        let labels: Vec<(String, String)> = with_rtd
            .iter()
            .map(|(k, r)| {
                (
                    format!("{} (τ = {:.1} s)", runs[*k].label, r.mean_s),
                    format!(
                        "{}: dispersion model, Pe = {}",
                        runs[*k].label,
                        r.peclet.map_or("-".into(), |p| format!("{p:.1}"))
                    ),
                )
            })
            .collect();
        let mut s = Vec::new();
        for (j, (_, r)) in with_rtd.iter().enumerate() {
            s.push(Series {
                label: &labels[j].0,
                x: &r.age_s,
                y: &r.e_per_s,
                dashed: false,
            });
            s.push(Series {
                label: &labels[j].1,
                x: &r.age_s,
                y: &models[j],
                dashed: true,
            });
        }
        plot::line_plot(
            &staged.path().join("rtd.png"),
            &LinePlot {
                title: "Residence time distribution E(t) from a tracer pulse",
                x_label: "time since the pulse (s)",
                y_label: "E(t) (1/s)",
                series: s,
                bands: vec![],
                log_x: false,
            },
        )?;
    }
    Ok(())
}

/// ROM velocity per axial slice at the end of the first run's schedule.
pub(super) fn plot_velocity(staged: &Staged, src: &RomSource, r: &RunSpec) -> anyhow::Result<()> {
    let (q, _) = r.schedule.query_at(r.t_end_s);
    let mut pred = src.rom.predictor();
    let m = src.rom.mesh.clone();
    let n = m.n_cells();
    let mut u = vec![0.0; 3 * n];
    pred.predict_into(q, &mut u)
        .context("ROM field for the velocity plot")?;
    for (c, name) in ["u_x", "u_y", "u_z"].iter().enumerate() {
        let panels = (0..m.nx)
            .map(|ix| {
                let mut values = Vec::with_capacity(m.ny * m.nz);
                for iz in 0..m.nz {
                    for iy in 0..m.ny {
                        let cell = m.index(ix, iy, iz);
                        values.push(if pred.is_active(cell) {
                            u[c * n + cell]
                        } else {
                            f64::NAN
                        });
                    }
                }
                let h = (m.hi[0] - m.lo[0]) / m.nx as f64;
                plot::Panel {
                    title: format!(
                        "slice {}, x = {:.3} m",
                        ix + 1,
                        m.lo[0] + (ix as f64 + 0.5) * h
                    ),
                    nx: m.ny,
                    ny: m.nz,
                    values,
                }
            })
            .collect();
        plot::panel_grid(
            &staged.path().join(format!("velocity_{}.png", &name.replace('_', ""))),
            &plot::PanelGrid {
                title: &format!(
                    "ROM {name} per axial slice at t = {} s ({} rpm, {:.1} s after the last change)",
                    r.t_end_s, q.rpm, q.t_since_change_s
                ),
                x_label: "y (cell)",
                y_label: "z (cell)",
                colour_label: &format!("{name} (m/s)"),
                panels,
                columns: m.nx.min(3),
                diverging: true,
            },
        )?;
    }
    Ok(())
}
