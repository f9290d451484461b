//! Shared helpers of the plot tests, the font test and the demo images.

use super::*;
use std::ops::Range;

/// Distinct RGB colours in a buffer (capped).
pub(super) fn distinct_colours(buf: &[u8]) -> usize {
    let mut seen = std::collections::HashSet::new();
    for px in buf.chunks_exact(3) {
        seen.insert((px[0], px[1], px[2]));
        if seen.len() > 10_000 {
            break;
        }
    }
    seen.len()
}

/// Near-black pixels (text, axes) in the rows `rows` of a `width`-wide RGB buffer.
pub(super) fn dark_pixels(buf: &[u8], width: u32, rows: Range<u32>) -> usize {
    let w = width as usize * 3;
    buf[rows.start as usize * w..rows.end as usize * w]
        .chunks_exact(3)
        .filter(|p| p[0] < 80 && p[1] < 80 && p[2] < 80)
        .count()
}

/// The file is a PNG of a plausible size.
pub(super) fn check_png(path: &Path) {
    let bytes = std::fs::read(path).expect("plot written");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert!(
        bytes.len() > 8_000,
        "{}: only {} bytes",
        path.display(),
        bytes.len()
    );
}

pub(super) fn velocity_panels(n: usize) -> Vec<Panel> {
    (0..n)
        .map(|k| {
            let mut values = Vec::with_capacity(36);
            for iy in 0..6 {
                for ix in 0..6 {
                    let (x, y) = (ix as f64 - 2.5, iy as f64 - 2.5);
                    values.push(0.05 * (k as f64 + 1.0) * (x * 0.4).sin() * (y * 0.5).cos());
                }
            }
            values[k % 36] = f64::NAN;
            Panel {
                title: format!("slice {k}, x = {:.2} m", 0.03 * k as f64),
                nx: 6,
                ny: 6,
                values,
            }
        })
        .collect()
}

#[test]
fn plot_text_renders_with_embedded_font() {
    let buf = render((300, 60), |root| {
        centred_text(root, "Hello 0123", bold(26.0), (150, 30))
    })
    .unwrap();
    assert!(dark_pixels(&buf, 300, 0..60) > 200, "no text pixels");
}

/// Writes `plot_line.png` and `plot_panels.png` into `$PLOT_DEMO_DIR` (when set), to look at.
#[test]
fn plot_demo_images() {
    let Some(dir) = std::env::var_os("PLOT_DEMO_DIR") else {
        return;
    };
    let dir = Path::new(&dir);
    let x: Vec<f64> = (0..=400).map(|i| i as f64 * 0.15).collect();
    let dem: Vec<f64> = x
        .iter()
        .enumerate()
        .map(|(i, t)| {
            if (150..160).contains(&i) {
                f64::NAN
            } else {
                0.6 * (-t / 12.0).exp() + 0.04 + 0.015 * (t * 2.3).sin()
            }
        })
        .collect();
    let rom: Vec<f64> = x.iter().map(|t| 0.6 * (-t / 11.5).exp() + 0.04).collect();
    let pbm: Vec<f64> = x.iter().map(|t| 0.62 * (-t / 13.0).exp() + 0.035).collect();
    let lo: Vec<f64> = rom
        .iter()
        .zip(&x)
        .map(|(v, t)| v - 0.02 - 0.002 * t)
        .collect();
    let hi: Vec<f64> = rom
        .iter()
        .zip(&x)
        .map(|(v, t)| v + 0.02 + 0.002 * t)
        .collect();
    let plot = LinePlot {
        title: "Relative standard deviation of the blend, 40 rpm",
        x_label: "time t (s)",
        y_label: "RSD of tracer mass fraction (-)",
        series: vec![
            Series {
                label: "DEM",
                x: &x,
                y: &dem,
                dashed: false,
            },
            Series {
                label: "ROM (Kriging)",
                x: &x,
                y: &rom,
                dashed: true,
            },
            Series {
                label: "PBM",
                x: &x,
                y: &pbm,
                dashed: false,
            },
        ],
        bands: vec![Band {
            label: "DEM ±2σ",
            x: &x,
            lo: &lo,
            hi: &hi,
        }],
        log_x: false,
    };
    line_plot(&dir.join("plot_line.png"), &plot).unwrap();
    let grid = PanelGrid {
        title: "Axial velocity in 6 cross-sections",
        x_label: "y cell (-)",
        y_label: "z cell (-)",
        colour_label: "axial velocity u_x (m/s)",
        panels: velocity_panels(6),
        columns: 3,
        diverging: true,
    };
    panel_grid(&dir.join("plot_panels.png"), &grid).unwrap();
}
