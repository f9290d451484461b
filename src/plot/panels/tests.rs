use super::*;
use crate::plot::tests::{check_png, dark_pixels, distinct_colours, velocity_panels};
use crate::plot::{fmt_log, nice_step};

#[test]
fn plot_panels_write_png_diverging() {
    let dir = tempfile::tempdir().unwrap();
    let grid = PanelGrid {
        title: "Axial velocity, 6 slices",
        x_label: "y cell",
        y_label: "z cell",
        colour_label: "u_x (m/s)",
        panels: velocity_panels(6),
        columns: 3,
        diverging: true,
    };
    let (size, buf) = render_panel_grid(&grid).unwrap();
    assert_eq!(
        size,
        (3 * PANEL_SIZE + COLOUR_BAR_W, GRID_TITLE_H + 2 * PANEL_SIZE)
    );
    assert!(distinct_colours(&buf) > 100);
    assert!(
        dark_pixels(&buf, size.0, 0..GRID_TITLE_H) > 300,
        "title missing"
    );
    let path = dir.path().join("panels.png");
    panel_grid(&path, &grid).unwrap();
    check_png(&path);
}

#[test]
fn plot_panels_constant_nan_empty_and_large() {
    let dir = tempfile::tempdir().unwrap();
    let big: Vec<f64> = (0..600 * 400).map(|i| (i as f64 * 1e-3).sin()).collect();
    let grids = [
        vec![Panel {
            title: "constant".into(),
            nx: 4,
            ny: 3,
            values: vec![2.0; 12],
        }],
        vec![Panel {
            title: "all NaN".into(),
            nx: 2,
            ny: 2,
            values: vec![f64::NAN; 4],
        }],
        vec![Panel {
            title: "empty".into(),
            nx: 0,
            ny: 0,
            values: vec![],
        }],
        vec![],
        vec![
            Panel {
                title: "large".into(),
                nx: 600,
                ny: 400,
                values: big,
            },
            Panel {
                title: "no values".into(),
                nx: 5,
                ny: 5,
                values: vec![],
            },
            Panel {
                title: "a very long panel title that cannot possibly fit the panel".into(),
                nx: 1,
                ny: 1,
                values: vec![f64::INFINITY],
            },
        ],
    ];
    for (i, panels) in grids.into_iter().enumerate() {
        for diverging in [false, true] {
            let grid = PanelGrid {
                title: "robustness",
                x_label: "x cell",
                y_label: "y cell",
                colour_label: "φ (-)",
                panels: panels
                    .iter()
                    .map(|p| Panel {
                        title: p.title.clone(),
                        nx: p.nx,
                        ny: p.ny,
                        values: p.values.clone(),
                    })
                    .collect(),
                columns: 0,
                diverging,
            };
            let path = dir.path().join(format!("grid{i}{diverging}.png"));
            panel_grid(&path, &grid).unwrap();
            check_png(&path);
        }
    }
}

#[test]
fn plot_panels_reject_bad_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let grid = PanelGrid {
        title: "bad",
        x_label: "x",
        y_label: "y",
        colour_label: "c",
        panels: vec![Panel {
            title: "p".into(),
            nx: 3,
            ny: 3,
            values: vec![1.0; 8],
        }],
        columns: 1,
        diverging: false,
    };
    assert!(panel_grid(&dir.path().join("bad.png"), &grid).is_err());
    let grid = PanelGrid {
        panels: vec![Panel {
            title: "p".into(),
            nx: usize::MAX,
            ny: 2,
            values: vec![1.0],
        }],
        ..grid
    };
    assert!(panel_grid(&dir.path().join("bad.png"), &grid).is_err());
    let grid = PanelGrid {
        panels: velocity_panels(2000),
        columns: 1,
        ..grid
    };
    assert!(panel_grid(&dir.path().join("bad.png"), &grid).is_err());
}

#[test]
fn plot_colour_maps_and_tick_labels() {
    let s = ColourScale::new(&velocity_panels(2), true);
    assert!(s.lo < 0.0 && (s.lo + s.hi).abs() < 1e-12);
    assert_eq!(s.colour(0.0), RGBColor(247, 247, 247));
    assert_eq!(s.colour(f64::NAN), NAN_GREY);
    let RGBColor(r, _, b) = s.colour(s.hi);
    assert!(r > b);
    let RGBColor(r, _, b) = s.colour(s.lo);
    assert!(b > r);
    assert_eq!(interpolate(&VIRIDIS, 0.0), RGBColor(68, 1, 84));
    assert_eq!(interpolate(&VIRIDIS, 1.0), RGBColor(253, 231, 37));

    assert_eq!(fmt_num(0.30000000000000004, 0.1, 1.0), "0.3");
    assert_eq!(fmt_num(-0.0, 0.1, 1.0), "0");
    assert_eq!(fmt_num(1.5e6, 5e5, 2e6), "1.5e6");
    assert_eq!(fmt_num(5e5, 5e5, 2e6), "5e5");
    assert_eq!(fmt_num(150_000.0, 50_000.0, 2e5), "150000");
    assert_eq!(fmt_num(2e-5, 1e-5, 1e-4), "2e-5");
    assert_eq!(fmt_num(1000.0, 200.0, 1000.0), "1000");
    assert_eq!(fmt_num(1.25, 0.25, 2.0), "1.25");
    assert_eq!(fmt_log(0.0010000000000000002, 0.001, 10.0), "0.001");
    assert_eq!(fmt_log(0.0010000000000000002, 1e-4, 10.0), "1e-3");
    assert_eq!(fmt_log(1e-4, 1e-4, 10.0), "1e-4");
    assert_eq!(fmt_log(300.0, 1.0, 1e3), "300");
    assert_eq!(fmt_log(300.0, 1.0, 1e7), "3e2");
    assert_eq!(nice_step(10.0, 11), 1.0);
    assert_eq!(nice_step(1.0, 8), 0.2);
}
