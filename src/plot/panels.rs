//! Heat-map panels ([`panel_grid`]): several panels sharing one colour scale and a colour
//! bar; non-finite cells are grey.

use std::path::Path;

use anyhow::{anyhow, ensure};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;

use super::{
    axis_range, bold, centred_text, fit_text, fmt_num, font, no_data_note, render, text_shift,
    usable, write_png, Area, Extent, TITLE_SIZE,
};

/// One heat-map panel: `values[iy * nx + ix]` on an `nx × ny` grid (NaN = masked, grey).
pub struct Panel {
    /// Panel title (e.g. "slice 3, x = 0.14 m").
    pub title: String,
    /// Columns.
    pub nx: usize,
    /// Rows.
    pub ny: usize,
    /// Row-major values, `ny · nx` long.
    pub values: Vec<f64>,
}

/// A grid of heat-map panels sharing one colour scale and a colour bar.
pub struct PanelGrid<'a> {
    /// Title above the grid.
    pub title: &'a str,
    /// Label of a panel's horizontal axis, with units.
    pub x_label: &'a str,
    /// Label of a panel's vertical axis, with units.
    pub y_label: &'a str,
    /// Colour-bar label, with units.
    pub colour_label: &'a str,
    /// Panels, laid out row by row.
    pub panels: Vec<Panel>,
    /// Panels per row.
    pub columns: usize,
    /// Diverging scale symmetric about 0 (velocities) instead of sequential.
    pub diverging: bool,
}

/// Write `grid` as a PNG at `path`.
///
/// `path` should end in `.png`; its folder must exist. Each panel is about 330 px square,
/// with the colour bar on the right. Row `iy = 0` is at the bottom of a panel; the tick
/// labels are 0-based cell indices (the panels carry no physical coordinates). Non-finite
/// values are grey and left out of the colour scale. A panel with no values (or a zero
/// dimension) is drawn with a "no data" note; one whose `values` is neither empty nor
/// `nx · ny` long is an error. `columns == 0` picks a near-square layout.
pub fn panel_grid(path: &Path, grid: &PanelGrid) -> anyhow::Result<()> {
    let (size, buf) = render_panel_grid(grid)?;
    write_png(path, size, &buf)
}

/// Side of one panel, px (shrunk when there are many columns).
const PANEL_SIZE: u32 = 330;
const COLOUR_BAR_W: u32 = 175;
const GRID_TITLE_H: u32 = 52;
/// Largest image a panel grid may become, px.
const MAX_PIXELS: u64 = 25_000_000;
const NAN_GREY: RGBColor = RGBColor(175, 175, 175);

/// Diverging blue-white-red ("RdBu" of ColorBrewer, reversed so blue is negative).
const RDBU: [(u8, u8, u8); 11] = [
    (5, 48, 97),
    (33, 102, 172),
    (67, 147, 195),
    (146, 197, 222),
    (209, 229, 240),
    (247, 247, 247),
    (253, 219, 199),
    (244, 165, 130),
    (214, 96, 77),
    (178, 24, 43),
    (103, 0, 31),
];

/// Sequential "viridis" at eleven evenly spaced stops.
const VIRIDIS: [(u8, u8, u8); 11] = [
    (68, 1, 84),
    (72, 36, 117),
    (65, 68, 135),
    (53, 95, 141),
    (42, 120, 142),
    (33, 145, 140),
    (34, 168, 132),
    (68, 191, 112),
    (122, 209, 81),
    (189, 223, 38),
    (253, 231, 37),
];

/// Piecewise-linear colour map through `stops` at `t ∈ [0, 1]` (clamped).
fn interpolate(stops: &[(u8, u8, u8)], t: f64) -> RGBColor {
    let t = if t.is_nan() { 0.5 } else { t.clamp(0.0, 1.0) };
    let f = t * (stops.len() - 1) as f64;
    let i = (f.floor() as usize).min(stops.len() - 2);
    let r = f - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    let mix = |p: u8, q: u8| (p as f64 + r * (q as f64 - p as f64)).round() as u8;
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// The shared colour scale of a panel grid.
#[derive(Clone, Copy, Debug)]
struct ColourScale {
    lo: f64,
    hi: f64,
    diverging: bool,
}

impl ColourScale {
    fn new(panels: &[Panel], diverging: bool) -> Self {
        let mut e = Extent::new();
        for v in panels.iter().flat_map(|p| p.values.iter()) {
            e.add(*v);
        }
        let (lo, hi) = if diverging {
            let m = if e.is_empty() {
                0.0
            } else {
                e.lo.abs().max(e.hi.abs())
            };
            let m = if m > 1e-200 { m } else { 1.0 };
            (-m, m)
        } else {
            axis_range(e, false, 0.0)
        };
        ColourScale { lo, hi, diverging }
    }

    fn at_fraction(&self, t: f64) -> RGBColor {
        interpolate(if self.diverging { &RDBU } else { &VIRIDIS }, t)
    }

    fn colour(&self, v: f64) -> RGBColor {
        if !usable(v) {
            return NAN_GREY;
        }
        self.at_fraction((v - self.lo) / (self.hi - self.lo))
    }
}

/// Render a panel grid into an RGB buffer; returns the image size too.
fn render_panel_grid(grid: &PanelGrid) -> anyhow::Result<((u32, u32), Vec<u8>)> {
    for (i, p) in grid.panels.iter().enumerate() {
        let cells =
            p.nx.checked_mul(p.ny)
                .ok_or_else(|| anyhow!("panel {i} ({:?}): {}×{} overflows", p.title, p.nx, p.ny))?;
        ensure!(
            p.values.is_empty() || p.values.len() == cells,
            "panel grid {:?}, panel {i} ({:?}): {} values for a {}×{} grid",
            grid.title,
            p.title,
            p.values.len(),
            p.nx,
            p.ny
        );
    }
    let n = grid.panels.len();
    let cols = match (n, grid.columns) {
        (0, _) => 1,
        (_, 0) => (n as f64).sqrt().ceil() as usize,
        (_, c) => c.min(n),
    };
    let rows = n.div_ceil(cols).max(1);
    let cell = if cols as u64 * PANEL_SIZE as u64 > 2_400 {
        (2_400 / cols as u64).max(200) as u32
    } else {
        PANEL_SIZE
    };
    let w = cols as u64 * cell as u64 + COLOUR_BAR_W as u64;
    let h = GRID_TITLE_H as u64 + rows as u64 * cell as u64;
    ensure!(
        w * h <= MAX_PIXELS,
        "panel grid {:?}: {n} panels in {cols} columns make a {w}×{h} px image, too large",
        grid.title
    );
    let size = (w as u32, h as u32);
    let scale = ColourScale::new(&grid.panels, grid.diverging);
    let any_masked = grid
        .panels
        .iter()
        .any(|p| p.values.iter().any(|v| !usable(*v)));
    let buf = render(size, |root| {
        let (top, rest) = root.split_vertically(GRID_TITLE_H);
        let (title, tsize) = fit_text(root, grid.title, TITLE_SIZE, true, size.0 - 40);
        centred_text(&top, &title, bold(tsize), (size.0 as i32 / 2, 27))?;
        let (panels_area, bar_area) = rest.split_horizontally(cols as u32 * cell);
        if n == 0 {
            no_data_note(&panels_area, "no data")?;
        } else {
            for (panel, area) in grid
                .panels
                .iter()
                .zip(panels_area.split_evenly((rows, cols)))
            {
                draw_panel(&area, panel, grid, &scale)?;
            }
        }
        draw_colour_bar(&bar_area, grid, &scale, any_masked)
    })?;
    Ok((size, buf))
}

/// Cell-index tick label: integers only.
fn fmt_index(v: &f64) -> String {
    if (v - v.round()).abs() < 1e-6 {
        format!("{}", v.round() as i64)
    } else {
        String::new()
    }
}

/// One heat map: title, axes with cell-index ticks, cells sampled per pixel.
fn draw_panel(
    area: &Area,
    panel: &Panel,
    grid: &PanelGrid,
    scale: &ColourScale,
) -> anyhow::Result<()> {
    let (aw, _) = area.dim_in_pixel();
    let (top, body) = area.split_vertically(34);
    let (title, tsize) = fit_text(area, &panel.title, 19.0, false, aw - 16);
    centred_text(&top, &title, font(tsize), (aw as i32 / 2, 20))?;

    let has_cells = panel.nx > 0 && panel.ny > 0 && !panel.values.is_empty();
    let (nx, ny) = if has_cells {
        (panel.nx, panel.ny)
    } else {
        (1, 1)
    };
    let (x_desc, xs) = fit_text(area, grid.x_label, 17.0, false, aw - 90);
    let (y_desc, ys) = fit_text(area, grid.y_label, 17.0, false, aw - 110);
    let mut chart = ChartBuilder::on(&body)
        .margin_left(6)
        .margin_right(18)
        .margin_top(4)
        .margin_bottom(8)
        .x_label_area_size(50)
        .y_label_area_size(58)
        .build_cartesian_2d(-0.5..nx as f64 - 0.5, -0.5..ny as f64 - 0.5)?;
    let mut mesh = chart.configure_mesh();
    mesh.disable_mesh()
        .x_labels(nx.min(7))
        .y_labels(ny.min(7))
        .x_label_formatter(&fmt_index)
        .y_label_formatter(&fmt_index)
        .label_style(font(15.0))
        .y_label_offset(text_shift(15.0))
        .axis_desc_style(font(xs.min(ys)))
        .x_desc(x_desc)
        .y_desc(y_desc);
    if !has_cells {
        mesh.disable_x_axis().disable_y_axis();
    }
    mesh.draw()?;

    let plot_area = chart.plotting_area().strip_coord_spec();
    let (pw, ph) = plot_area.dim_in_pixel();
    if !has_cells {
        plot_area.draw(&Rectangle::new(
            [(0, 0), (pw as i32 - 1, ph as i32 - 1)],
            RGBColor(160, 160, 160),
        ))?;
        return no_data_note(&plot_area, "no data");
    }
    // Sample the cell under each pixel centre (exact for small grids, decimating for big).
    let col_of: Vec<usize> = (0..pw)
        .map(|px| (((px as f64 + 0.5) / pw as f64 * nx as f64) as usize).min(nx - 1))
        .collect();
    for py in 0..ph {
        let from_top = (((py as f64 + 0.5) / ph as f64 * ny as f64) as usize).min(ny - 1);
        let iy = ny - 1 - from_top;
        for (px, &ix) in col_of.iter().enumerate() {
            let c = scale.colour(panel.values[iy * nx + ix]);
            plot_area.draw_pixel((px as i32, py as i32), &c)?;
        }
    }
    plot_area.draw(&Rectangle::new(
        [(0, 0), (pw as i32 - 1, ph as i32 - 1)],
        BLACK.stroke_width(1),
    ))?;
    if !panel.values.iter().any(|v| usable(*v)) {
        no_data_note(&plot_area, "no finite data")?;
    }
    Ok(())
}

/// Ticks at multiples of a 1-2-5 step within `lo..=hi`, at most `max_points` of them;
/// returns the step too.
fn linear_ticks(lo: f64, hi: f64, max_points: usize) -> (Vec<f64>, f64) {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return (vec![lo], 1.0);
    }
    let base = 10f64.powf((span / max_points.max(1) as f64).log10().floor());
    for j in 0..4 {
        for m in [1.0, 2.0, 5.0] {
            let step = m * base * 10f64.powi(j);
            let (first, last) = ((lo / step - 1e-9).ceil(), (hi / step + 1e-9).floor());
            if last - first + 1.0 <= max_points as f64 {
                let ticks = (first as i64..=last as i64)
                    .map(|k| k as f64 * step)
                    .collect();
                return (ticks, step);
            }
        }
    }
    (vec![lo, hi], span)
}

/// The vertical colour bar with ticks, its label and (if any cell is masked) a NaN swatch.
fn draw_colour_bar(
    area: &Area,
    grid: &PanelGrid,
    scale: &ColourScale,
    any_masked: bool,
) -> anyhow::Result<()> {
    const TICK_FONT: f64 = 15.0;
    let (aw, ah) = area.dim_in_pixel();
    let (x0, x1) = (16, 46);
    let top = 40;
    let bottom = (ah as i32 - if any_masked { 110 } else { 66 }).max(top + 50);
    let len = (bottom - top) as f64;
    for py in top..=bottom {
        let c = scale.at_fraction((bottom - py) as f64 / len);
        area.draw(&PathElement::new(vec![(x0, py), (x1, py)], c))?;
    }
    area.draw(&Rectangle::new([(x0, top), (x1, bottom)], BLACK))?;

    let (ticks, step) = linear_ticks(scale.lo, scale.hi, 9);
    let label_style = font(TICK_FONT).pos(Pos::new(HPos::Left, VPos::Center));
    let mut widest = 0;
    for v in ticks {
        let y = bottom - ((v - scale.lo) / (scale.hi - scale.lo) * len).round() as i32;
        if !(top..=bottom).contains(&y) {
            continue;
        }
        let text = fmt_num(v, step, scale.lo.abs().max(scale.hi.abs()));
        widest = widest.max(area.estimate_text_size(&text, &label_style)?.0 as i32);
        area.draw(&PathElement::new(vec![(x1, y), (x1 + 6, y)], BLACK))?;
        area.draw_text(&text, &label_style, (x1 + 10, y + text_shift(TICK_FONT)))?;
    }

    let (desc, dsize) = fit_text(area, grid.colour_label, 18.0, false, len as u32);
    let half = (0.45 * dsize) as i32;
    let xc = (x1 + 10 + widest + 14 + half).min(aw as i32 - half - 2);
    let style = font(dsize)
        .transform(FontTransform::Rotate270)
        .pos(Pos::new(HPos::Center, VPos::Center));
    if !desc.is_empty() {
        area.draw_text(&desc, &style, (xc + text_shift(dsize), (top + bottom) / 2))?;
    }

    if any_masked {
        let y0 = bottom + 40;
        area.draw(&Rectangle::new(
            [(x0, y0), (x1, y0 + 22)],
            NAN_GREY.filled(),
        ))?;
        area.draw(&Rectangle::new([(x0, y0), (x1, y0 + 22)], BLACK))?;
        area.draw_text(
            "NaN",
            &label_style,
            (x1 + 10, y0 + 11 + text_shift(TICK_FONT)),
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
