use super::*;
use crate::plot::tests::{check_png, dark_pixels, distinct_colours};

fn sample_line_plot<'a>(x: &'a [f64], y: &'a [f64], fit: &'a [f64]) -> LinePlot<'a> {
    LinePlot {
        title: "Mixing index vs time",
        x_label: "time t (s)",
        y_label: "RSD (-)",
        series: vec![
            Series {
                label: "DEM",
                x,
                y,
                dashed: false,
            },
            Series {
                label: "ROM fit",
                x,
                y: fit,
                dashed: true,
            },
        ],
        bands: vec![],
        log_x: false,
    }
}

#[test]
fn plot_line_writes_png_with_bands_and_dashes() {
    let dir = tempfile::tempdir().unwrap();
    let x: Vec<f64> = (0..200).map(|i| i as f64 * 0.05).collect();
    let y: Vec<f64> = x.iter().map(|t| (-t / 3.0).exp()).collect();
    let fit: Vec<f64> = x.iter().map(|t| (-t / 2.9).exp() + 0.01).collect();
    let lo: Vec<f64> = y.iter().map(|v| v - 0.05).collect();
    let hi: Vec<f64> = y.iter().map(|v| v + 0.05).collect();
    let mut plot = sample_line_plot(&x, &y, &fit);
    plot.bands.push(Band {
        label: "±2σ",
        x: &x,
        lo: &lo,
        hi: &hi,
    });
    let buf = render_line_plot(&plot).unwrap();
    assert!(distinct_colours(&buf) > 50);
    assert!(dark_pixels(&buf, LINE_SIZE.0, 0..48) > 300, "title missing");
    let path = dir.path().join("line.png");
    line_plot(&path, &plot).unwrap();
    check_png(&path);
}

#[test]
fn plot_line_log_x_skips_nonpositive_x() {
    let dir = tempfile::tempdir().unwrap();
    let x: Vec<f64> = (-5..300).map(|i| i as f64 * 0.7).collect();
    let y: Vec<f64> = x.iter().map(|v| v.max(1e-3).ln()).collect();
    let plot = LinePlot {
        title: "log x",
        x_label: "frequency f (Hz)",
        y_label: "gain (dB)",
        series: vec![Series {
            label: "ln f",
            x: &x,
            y: &y,
            dashed: false,
        }],
        bands: vec![],
        log_x: true,
    };
    let path = dir.path().join("log.png");
    line_plot(&path, &plot).unwrap();
    check_png(&path);
    // Within one decade, and a constant x.
    let x2 = [2.0, 3.0, 7.0];
    let x3 = [5.0, 5.0, 5.0];
    for xs in [&x2, &x3] {
        let plot = LinePlot {
            title: "log x",
            series: vec![Series {
                label: "a",
                x: xs,
                y: &[1.0, 2.0, 3.0],
                dashed: false,
            }],
            bands: vec![],
            ..plot
        };
        line_plot(&path, &plot).unwrap();
    }
}

#[test]
fn plot_line_nan_and_inf_are_gaps() {
    let x: Vec<f64> = (0..100).map(f64::from).collect();
    let mut y: Vec<f64> = x.iter().map(|v| v.sin()).collect();
    y[10] = f64::NAN;
    y[11] = f64::INFINITY;
    y[50] = f64::NAN;
    y[52] = f64::NAN; // leaves y[51] isolated
    let mut xs = x.clone();
    xs[80] = f64::NEG_INFINITY;
    let s = Series {
        label: "s",
        x: &xs,
        y: &y,
        dashed: false,
    };
    let plot = LinePlot {
        title: "gaps",
        x_label: "x (m)",
        y_label: "y (m)",
        series: vec![s],
        bands: vec![],
        log_x: false,
    };
    let (lines, _) = prepare_lines(&plot).unwrap();
    let lens: Vec<usize> = lines[0].segments.iter().map(Vec::len).collect();
    assert_eq!(lens, vec![10, 38, 1, 27, 19]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("gaps.png");
    line_plot(&path, &plot).unwrap();
    check_png(&path);
}

#[test]
fn plot_line_empty_and_all_nan_give_no_data_plot() {
    let dir = tempfile::tempdir().unwrap();
    let nan = [f64::NAN; 5];
    let x = [1.0, 2.0, 3.0, 4.0, 5.0];
    let case = |i: usize| match i {
        0 => vec![],
        1 => vec![Series {
            label: "empty",
            x: &[],
            y: &[],
            dashed: false,
        }],
        _ => vec![Series {
            label: "all NaN",
            x: &x,
            y: &nan,
            dashed: true,
        }],
    };
    for i in 0..3 {
        for log_x in [false, true] {
            let plot = LinePlot {
                title: "",
                x_label: "",
                y_label: "",
                series: case(i),
                bands: vec![Band {
                    label: "band",
                    x: &x,
                    lo: &nan,
                    hi: &nan,
                }],
                log_x,
            };
            let buf = render_line_plot(&plot).unwrap();
            assert!(distinct_colours(&buf) > 5);
            let path = dir.path().join(format!("empty{i}{log_x}.png"));
            line_plot(&path, &plot).unwrap();
            check_png(&path);
        }
    }
}

#[test]
fn plot_line_constant_and_single_point() {
    let dir = tempfile::tempdir().unwrap();
    for (x, y) in [
        (vec![0.0, 1.0, 2.0], vec![3.5, 3.5, 3.5]),
        (vec![0.0, 1.0, 2.0], vec![0.0, 0.0, 0.0]),
        (vec![1.0], vec![2.0]),
        (vec![1e9, 1e9 + 1e-3], vec![1e-30, 1e-30]),
    ] {
        let plot = LinePlot {
            title: "constant",
            x_label: "t (s)",
            y_label: "c (-)",
            series: vec![Series {
                label: "c",
                x: &x,
                y: &y,
                dashed: false,
            }],
            bands: vec![],
            log_x: false,
        };
        let path = dir.path().join("const.png");
        line_plot(&path, &plot).unwrap();
        check_png(&path);
    }
    let e = Extent { lo: 3.5, hi: 3.5 };
    let (a, b) = axis_range(e, false, 0.05);
    assert!(a < 3.5 && b > 3.5);
    let (a, b) = axis_range(Extent { lo: 0.0, hi: 0.0 }, false, 0.05);
    assert_eq!((a, b), (-1.0, 1.0));
}

#[test]
fn plot_line_decimates_huge_series() {
    let n = 300_000;
    let x: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
    let mut y: Vec<f64> = x
        .iter()
        .map(|t| (t * 7.0).sin() + 0.1 * (t * 500.0).sin())
        .collect();
    y[150_000] = f64::NAN;
    let plot = LinePlot {
        title: "huge",
        x_label: "t (s)",
        y_label: "v (m/s)",
        series: vec![Series {
            label: "v",
            x: &x,
            y: &y,
            dashed: false,
        }],
        bands: vec![Band {
            label: "b",
            x: &x,
            lo: &y,
            hi: &x,
        }],
        log_x: false,
    };
    let (lines, bands) = prepare_lines(&plot).unwrap();
    let kept: usize = lines[0].segments.iter().map(Vec::len).sum();
    assert!(kept <= 2 * DECIMATE_BUCKETS, "{kept} points kept");
    assert_eq!(lines[0].segments.len(), 2);
    // The envelope survives.
    let max = lines[0]
        .segments
        .iter()
        .flatten()
        .map(|p| p.1)
        .fold(f64::MIN, f64::max);
    assert!(max > 1.05);
    assert!(bands[0].polygons.iter().map(Vec::len).sum::<usize>() <= 4 * DECIMATE_BUCKETS);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("huge.png");
    line_plot(&path, &plot).unwrap();
    check_png(&path);
}

#[test]
fn plot_line_errors_instead_of_panicking() {
    let dir = tempfile::tempdir().unwrap();
    let plot = LinePlot {
        title: "bad",
        x_label: "x",
        y_label: "y",
        series: vec![Series {
            label: "s",
            x: &[1.0, 2.0],
            y: &[1.0],
            dashed: false,
        }],
        bands: vec![],
        log_x: false,
    };
    assert!(line_plot(&dir.path().join("bad.png"), &plot).is_err());
    let plot = LinePlot {
        series: vec![Series {
            label: "s",
            x: &[1.0, 2.0],
            y: &[1.0, 3.0],
            dashed: false,
        }],
        ..plot
    };
    let missing = dir.path().join("no/such/folder/p.png");
    assert!(line_plot(&missing, &plot).is_err());
}
