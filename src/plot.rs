//! PNG plots (plotters, bitmap backend) with an embedded font, so that text renders on a
//! machine with no fonts installed.
//!
//! Two kinds of figure: [`line_plot`] (lines, dashed lines and shaded bands, optional log x)
//! and [`panel_grid`] (heat maps of several panels sharing one colour scale and a colour bar).
//! Both are robust to bad data: non-finite values are gaps (lines) or grey cells (heat maps),
//! empty inputs give a valid figure with a "no data" note, constant data gets a padded range
//! and very long series are decimated. Errors come back as `anyhow` errors; a panic inside
//! plotters is caught and turned into an error as well.
//!
//! The text is DejaVu Sans (`assets/fonts/`, licence in `assets/fonts/LICENSE-DejaVu.txt`),
//! compiled into the binary and registered with plotters' `ab_glyph` font backend as the
//! `"sans-serif"` family.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::OnceLock;

use anyhow::{anyhow, bail, ensure, Context};
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle, FontTransform};

/// One line of a line plot.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Abscissae.
    pub x: &'a [f64],
    /// Ordinates (NaN = gap).
    pub y: &'a [f64],
    /// Draw dashed (e.g. a reference or fitted curve).
    pub dashed: bool,
}

/// A shaded band `lo..hi` over `x` (e.g. a ±2σ band).
pub struct Band<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Abscissae.
    pub x: &'a [f64],
    /// Lower edge.
    pub lo: &'a [f64],
    /// Upper edge.
    pub hi: &'a [f64],
}

/// A line plot with axis labels (with units) and a legend.
pub struct LinePlot<'a> {
    /// Title above the plot.
    pub title: &'a str,
    /// x-axis label, with units.
    pub x_label: &'a str,
    /// y-axis label, with units.
    pub y_label: &'a str,
    /// Lines.
    pub series: Vec<Series<'a>>,
    /// Shaded bands, drawn below the lines.
    pub bands: Vec<Band<'a>>,
    /// Logarithmic x axis.
    pub log_x: bool,
}

/// Write `plot` as a PNG at `path` (1000 × 600 px).
///
/// `path` should end in `.png`; its folder must exist. Series `i` and band `i` share the
/// `i`-th colour of the palette, so a band drawn around a series matches it. Points with a
/// non-finite coordinate (or `x ≤ 0` on a log axis) are gaps that split the line; an isolated
/// point is drawn as a dot. A series or band whose slices differ in length is an error.
/// Series longer than 200 000 points are decimated (min/max per bucket) before drawing.
pub fn line_plot(path: &Path, plot: &LinePlot) -> anyhow::Result<()> {
    let buf = render_line_plot(plot)?;
    write_png(path, LINE_SIZE, &buf)
}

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

// ---------------------------------------------------------------------------------------
// Fonts, rendering and PNG output.

/// Font family every text of these plots uses (also plotters' default family).
const FAMILY: &str = "sans-serif";
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
static DEJAVU_SANS_BOLD: &[u8] = include_bytes!("../assets/fonts/DejaVuSans-Bold.ttf");

/// Register the embedded fonts with plotters (once per process).
fn ensure_fonts() -> anyhow::Result<()> {
    static LOADED: OnceLock<bool> = OnceLock::new();
    let ok = *LOADED.get_or_init(|| {
        register_font(FAMILY, FontStyle::Normal, DEJAVU_SANS).is_ok()
            && register_font(FAMILY, FontStyle::Bold, DEJAVU_SANS_BOLD).is_ok()
    });
    ensure!(ok, "the embedded DejaVu Sans font could not be loaded");
    Ok(())
}

type Area<'b> = DrawingArea<BitMapBackend<'b>, Shift>;

/// Draw into a fresh white RGB buffer of `size`, catching any panic inside plotters.
fn render(
    size: (u32, u32),
    draw: impl FnOnce(&Area) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<u8>> {
    ensure_fonts()?;
    let len = size.0 as usize * size.1 as usize * 3;
    let mut buf = vec![255u8; len];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE)?;
        match catch_unwind(AssertUnwindSafe(|| draw(&root))) {
            Ok(result) => result?,
            Err(payload) => {
                let msg = payload
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "unknown panic".into());
                bail!("plotting failed (panic in plotters): {msg}");
            }
        }
        root.present()?;
    }
    Ok(buf)
}

/// Write an RGB buffer as a PNG (the format follows from the extension of `path`).
fn write_png(path: &Path, size: (u32, u32), buf: &[u8]) -> anyhow::Result<()> {
    let mut backend = BitMapBackend::new(path, size);
    backend
        .blit_bitmap((0, 0), size, buf)
        .map_err(|e| anyhow!("{e}"))
        .and_then(|_| backend.present().map_err(|e| anyhow!("{e}")))
        .with_context(|| format!("writing plot {}", path.display()))
}

/// Text style of the plot family.
fn font(size: f64) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

/// Bold text style of the plot family.
fn bold(size: f64) -> TextStyle<'static> {
    (FAMILY, size, FontStyle::Bold).into_font().color(&BLACK)
}

/// plotters' `ab_glyph` backend puts the baseline at half the font size below the anchor
/// box's top, so vertically centred text sits about a quarter of its size too high. This is
/// the downward correction for text of `size` px.
fn text_shift(size: f64) -> i32 {
    (0.27 * size).round() as i32
}

/// `text` at `size` (or smaller, down to 13 px, then cut with "…") so that it fits `max_w`.
fn fit_text(area: &Area, text: &str, size: f64, is_bold: bool, max_w: u32) -> (String, f64) {
    let style_of = |s: f64| if is_bold { bold(s) } else { font(s) };
    let width = |t: &str, s: f64| {
        area.estimate_text_size(t, &style_of(s))
            .map(|(w, _)| w)
            .unwrap_or(0)
    };
    let mut s = size;
    while s > 13.0 && width(text, s) > max_w {
        s -= 1.0;
    }
    if width(text, s) <= max_w {
        return (text.to_string(), s);
    }
    let mut chars: Vec<char> = text.chars().collect();
    while !chars.is_empty() {
        chars.pop();
        let t: String = chars.iter().collect::<String>() + "…";
        if width(&t, s) <= max_w {
            return (t, s);
        }
    }
    (String::new(), s)
}

/// Draw `text` centred (both ways, corrected for the font backend) at `pos` in `area`.
fn centred_text(area: &Area, text: &str, style: TextStyle, pos: (i32, i32)) -> anyhow::Result<()> {
    if text.is_empty() {
        return Ok(());
    }
    let size = style.font.get_size();
    let style = style.pos(Pos::new(HPos::Center, VPos::Center));
    area.draw_text(text, &style, (pos.0, pos.1 + text_shift(size)))?;
    Ok(())
}

/// A grey "no data" note in the middle of `area`.
fn no_data_note(area: &Area, text: &str) -> anyhow::Result<()> {
    let (w, h) = area.dim_in_pixel();
    let style = font(22.0).color(&RGBColor(110, 110, 110));
    centred_text(area, text, style, (w as i32 / 2, h as i32 / 2))
}

// ---------------------------------------------------------------------------------------
// Numbers, ranges and tick labels.

/// Largest magnitude plotted; anything beyond is treated as non-finite (it would overflow
/// the range arithmetic).
const LIMIT: f64 = 1e300;

fn usable(v: f64) -> bool {
    v.is_finite() && v.abs() <= LIMIT
}

/// Running min/max of the usable values seen.
#[derive(Clone, Copy, Debug)]
struct Extent {
    lo: f64,
    hi: f64,
}

impl Extent {
    fn new() -> Self {
        Extent {
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }
    fn add(&mut self, v: f64) {
        if usable(v) {
            self.lo = self.lo.min(v);
            self.hi = self.hi.max(v);
        }
    }
    fn is_empty(&self) -> bool {
        self.lo > self.hi
    }
}

/// Axis range for the values in `e`: `pad_frac` of the span on either side (linear), a
/// padded range for constant data, a default for no data, and on a log axis a range that
/// shows at least two decade ticks.
fn axis_range(e: Extent, log: bool, pad_frac: f64) -> (f64, f64) {
    if e.is_empty() {
        return if log { (1.0, 10.0) } else { (0.0, 1.0) };
    }
    let (lo, hi) = (e.lo, e.hi);
    if log {
        // `e` only holds positive values on a log axis.
        let (a, b) = (lo.log10(), hi.log10());
        if b - a < 1e-9 {
            return (lo / 10.0, hi * 10.0);
        }
        let decades_inside = b.floor() - a.ceil() + 1.0;
        if decades_inside >= 2.0 {
            return (lo, hi);
        }
        return (10f64.powf(a.floor()), 10f64.powf(b.ceil()));
    }
    let span = hi - lo;
    let mag = lo.abs().max(hi.abs());
    if span <= 1e-9 * mag || span < 1e-200 {
        let pad = if mag > 1e-200 { 0.1 * mag } else { 1.0 };
        return (lo - pad, hi + pad);
    }
    let pad = span * pad_frac;
    (lo - pad, hi + pad)
}

/// The tick step plotters will about pick for `span` with at most `max_points` ticks
/// (1, 2 or 5 times a power of ten).
fn nice_step(span: f64, max_points: usize) -> f64 {
    if !(span > 0.0 && span.is_finite()) {
        return 1.0;
    }
    let raw = span / (max_points.max(2) - 1) as f64;
    let exp = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0] {
        if m * exp >= raw * (1.0 - 1e-9) {
            return m * exp;
        }
    }
    10.0 * exp
}

/// Drop trailing zeros (and a trailing point) of a decimal number; "-0" → "0".
fn trim_zeros(s: &str) -> String {
    let t = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    };
    if t == "-0" {
        "0".into()
    } else {
        t.into()
    }
}

/// A tick label for `v` on an axis with tick spacing about `step` whose ends reach
/// magnitude `scale`: plain decimals with as many digits as the step needs, or, when the
/// axis is very large (≥ 1e6) or very small (< 1e-3), `1.5e-4` style on every tick.
fn fmt_num(v: f64, step: f64, scale: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    let step = if step.is_finite() && step > 0.0 {
        step
    } else {
        1.0
    };
    let mag = v.abs();
    if mag < step * 1e-6 {
        return "0".into();
    }
    let step_exp = step.log10().floor() as i32;
    if !(1e-3..1e6).contains(&scale.abs()) {
        let e = mag.log10().floor() as i32;
        let digits = (e - step_exp + 1).clamp(0, 6) as usize;
        let s = format!("{v:.digits$e}");
        match s.split_once('e') {
            Some((m, ex)) => format!("{}e{ex}", trim_zeros(m)),
            None => s,
        }
    } else {
        let decimals = (1 - step_exp).clamp(0, 10) as usize;
        trim_zeros(&format!("{v:.decimals$}"))
    }
}

/// A tick label on a log axis `lo..hi` (ticks at 1, 2, …, 9 times powers of ten): all in
/// `1e-4` style when the axis reaches below 1e-3 or up to 1e6, else plain.
fn fmt_log(v: f64, lo: f64, hi: f64) -> String {
    let scale = if hi >= 1e6 {
        hi
    } else if lo < 1e-3 {
        lo
    } else {
        v
    };
    fmt_num(v, v.abs() / 10.0, scale)
}

// ---------------------------------------------------------------------------------------
// Line plots.

const LINE_SIZE: (u32, u32) = (1000, 600);
/// Series with more points than this are decimated …
const MAX_POINTS: usize = 200_000;
/// … into this many buckets (min and max of each kept).
const DECIMATE_BUCKETS: usize = 1_500;

const TITLE_SIZE: f64 = 26.0;
const DESC_SIZE: f64 = 20.0;
const TICK_SIZE: f64 = 17.0;
const LEGEND_SIZE: f64 = 18.0;

/// Palette (matplotlib's "tab10").
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

type Pt = (f64, f64);

/// A series split at its gaps (and decimated when huge).
struct PreparedLine {
    label: String,
    dashed: bool,
    colour: RGBColor,
    segments: Vec<Vec<Pt>>,
}

/// A band as filled polygons, one per gap-free stretch.
struct PreparedBand {
    label: String,
    colour: RGBColor,
    polygons: Vec<Vec<Pt>>,
}

/// Split `n` points into gap-free segments; `point(i)` is `None` for a gap. Above
/// [`MAX_POINTS`] the points are bucketed and each bucket keeps its min and max (in index
/// order), so that the envelope of the line survives.
fn segments(n: usize, point: impl Fn(usize) -> Option<Pt>) -> Vec<Vec<Pt>> {
    let mut segs = Vec::new();
    let mut cur: Vec<Pt> = Vec::new();
    if n <= MAX_POINTS {
        for i in 0..n {
            match point(i) {
                Some(p) => cur.push(p),
                None if !cur.is_empty() => segs.push(std::mem::take(&mut cur)),
                None => {}
            }
        }
    } else {
        let bucket = n.div_ceil(DECIMATE_BUCKETS);
        for start in (0..n).step_by(bucket) {
            let mut lo: Option<(usize, Pt)> = None;
            let mut hi: Option<(usize, Pt)> = None;
            let mut gap = false;
            for i in start..(start + bucket).min(n) {
                match point(i) {
                    Some(p) => {
                        if lo.is_none_or(|(_, q)| p.1 < q.1) {
                            lo = Some((i, p));
                        }
                        if hi.is_none_or(|(_, q)| p.1 > q.1) {
                            hi = Some((i, p));
                        }
                    }
                    None => gap = true,
                }
            }
            if let (Some(a), Some(b)) = (lo, hi) {
                let (first, second) = if a.0 <= b.0 { (a, b) } else { (b, a) };
                cur.push(first.1);
                if second.0 != first.0 {
                    cur.push(second.1);
                }
            }
            if gap && !cur.is_empty() {
                segs.push(std::mem::take(&mut cur));
            }
        }
    }
    if !cur.is_empty() {
        segs.push(cur);
    }
    segs
}

/// Gap-free stretches of a band as `(x, lo, hi)`, bucketed (outer envelope) when huge.
fn band_stretches(
    n: usize,
    point: impl Fn(usize) -> Option<(f64, f64, f64)>,
) -> Vec<Vec<(f64, f64, f64)>> {
    let mut out = Vec::new();
    let mut cur = Vec::new();
    let bucket = if n <= MAX_POINTS {
        1
    } else {
        n.div_ceil(DECIMATE_BUCKETS)
    };
    for start in (0..n).step_by(bucket) {
        let mut gap = false;
        let mut first_x = None;
        let mut last_x = 0.0;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for i in start..(start + bucket).min(n) {
            match point(i) {
                Some((x, l, h)) => {
                    first_x.get_or_insert(x);
                    last_x = x;
                    lo = lo.min(l.min(h));
                    hi = hi.max(l.max(h));
                }
                None => gap = true,
            }
        }
        if let Some(fx) = first_x {
            cur.push((fx, lo, hi));
            if bucket > 1 && last_x != fx {
                cur.push((last_x, lo, hi));
            }
        }
        if gap && !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// Check the lengths and split/decimate every series and band.
fn prepare_lines(plot: &LinePlot) -> anyhow::Result<(Vec<PreparedLine>, Vec<PreparedBand>)> {
    let log = plot.log_x;
    let x_ok = |x: f64| usable(x) && (!log || x > 0.0);
    let mut lines = Vec::with_capacity(plot.series.len());
    for (i, s) in plot.series.iter().enumerate() {
        ensure!(
            s.x.len() == s.y.len(),
            "plot {:?}, series {:?}: x has {} points but y has {}",
            plot.title,
            s.label,
            s.x.len(),
            s.y.len()
        );
        let segs = segments(s.x.len(), |j| {
            let (x, y) = (s.x[j], s.y[j]);
            (x_ok(x) && usable(y)).then_some((x, y))
        });
        lines.push(PreparedLine {
            label: s.label.to_string(),
            dashed: s.dashed,
            colour: PALETTE[i % PALETTE.len()],
            segments: segs,
        });
    }
    let mut bands = Vec::with_capacity(plot.bands.len());
    for (i, b) in plot.bands.iter().enumerate() {
        ensure!(
            b.x.len() == b.lo.len() && b.x.len() == b.hi.len(),
            "plot {:?}, band {:?}: x, lo and hi have {}, {} and {} points",
            plot.title,
            b.label,
            b.x.len(),
            b.lo.len(),
            b.hi.len()
        );
        let stretches = band_stretches(b.x.len(), |j| {
            let (x, l, h) = (b.x[j], b.lo[j], b.hi[j]);
            (x_ok(x) && usable(l) && usable(h)).then_some((x, l, h))
        });
        let polygons = stretches
            .into_iter()
            .map(|st| {
                let mut poly: Vec<Pt> = st.iter().map(|&(x, l, _)| (x, l)).collect();
                poly.extend(st.iter().rev().map(|&(x, _, h)| (x, h)));
                poly
            })
            .collect();
        bands.push(PreparedBand {
            label: b.label.to_string(),
            colour: PALETTE[i % PALETTE.len()],
            polygons,
        });
    }
    Ok((lines, bands))
}

/// The legend corner that covers the fewest data points.
fn legend_corner(
    lines: &[PreparedLine],
    x: (f64, f64),
    y: (f64, f64),
    log_x: bool,
    entries: usize,
) -> SeriesLabelPosition {
    let tx = |v: f64| if log_x { v.log10() } else { v };
    let (x0, x1) = (tx(x.0), tx(x.1));
    let (wx, wy) = (0.4, ((entries as f64 * 28.0 + 30.0) / 440.0).min(0.9));
    let mut counts = [0usize; 4]; // UR, UL, LR, LL
    for line in lines {
        let total: usize = line.segments.iter().map(Vec::len).sum();
        let stride = (total / 5_000).max(1);
        for p in line.segments.iter().flatten().step_by(stride) {
            let u = (tx(p.0) - x0) / (x1 - x0);
            let v = (p.1 - y.0) / (y.1 - y.0);
            let (right, left) = (u >= 1.0 - wx, u <= wx);
            let (top, bottom) = (v >= 1.0 - wy, v <= wy);
            counts[0] += usize::from(right && top);
            counts[1] += usize::from(left && top);
            counts[2] += usize::from(right && bottom);
            counts[3] += usize::from(left && bottom);
        }
    }
    let best = (0..4).min_by_key(|&i| counts[i]).unwrap_or(0);
    match best {
        0 => SeriesLabelPosition::UpperRight,
        1 => SeriesLabelPosition::UpperLeft,
        2 => SeriesLabelPosition::LowerRight,
        _ => SeriesLabelPosition::LowerLeft,
    }
}

/// Render a line plot into an RGB buffer of [`LINE_SIZE`].
fn render_line_plot(plot: &LinePlot) -> anyhow::Result<Vec<u8>> {
    let (lines, bands) = prepare_lines(plot)?;
    let mut ex = Extent::new();
    let mut ey = Extent::new();
    for p in lines.iter().flat_map(|l| l.segments.iter().flatten()) {
        ex.add(p.0);
        ey.add(p.1);
    }
    for p in bands.iter().flat_map(|b| b.polygons.iter().flatten()) {
        ex.add(p.0);
        ey.add(p.1);
    }
    let has_data = !ex.is_empty();
    let x = axis_range(ex, plot.log_x, 0.0);
    let y = axis_range(ey, false, 0.05);
    render(LINE_SIZE, |root| {
        let (w, _) = root.dim_in_pixel();
        let (top, body) = root.split_vertically(48);
        let (title, size) = fit_text(root, plot.title, TITLE_SIZE, true, w - 40);
        centred_text(&top, &title, bold(size), (w as i32 / 2, 26))?;

        let y_step = nice_step(y.1 - y.0, 8);
        let y_scale = y.0.abs().max(y.1.abs());
        let y_fmt = move |v: &f64| fmt_num(*v, y_step, y_scale);
        // Room for the widest y tick label, the ticks and the rotated axis label.
        let widest = [y.0, y.1, 0.5 * (y.0 + y.1), y.0 + y_step, y.1 - y_step]
            .iter()
            .map(|&v| {
                body.estimate_text_size(&y_fmt(&v), &font(TICK_SIZE))
                    .map(|(w, _)| w)
                    .unwrap_or(60)
            })
            .max()
            .unwrap_or(60);
        let y_area = widest + 44;
        let (x_desc, x_desc_size) = fit_text(root, plot.x_label, DESC_SIZE, false, w - 200);
        let (y_desc, y_desc_size) = fit_text(root, plot.y_label, DESC_SIZE, false, 460);
        let desc_size = x_desc_size.min(y_desc_size);

        let mut builder = ChartBuilder::on(&body);
        builder
            .margin_left(14)
            .margin_right(32)
            .margin_top(6)
            .margin_bottom(10)
            .x_label_area_size(64)
            .y_label_area_size(y_area);
        let env = ChartEnv {
            plot,
            lines: &lines,
            bands: &bands,
            has_data,
            x,
            y,
            x_desc: &x_desc,
            y_desc: &y_desc,
            desc_size,
        };
        if plot.log_x {
            // plotters repeats a decade tick when it adds 2…9 minor ticks: label it once.
            let seen = std::cell::RefCell::new(Vec::<f64>::new());
            let x_fmt = |v: &f64| {
                let mut seen = seen.borrow_mut();
                if seen.iter().any(|u| (u - v).abs() <= 1e-9 * v.abs()) {
                    return String::new();
                }
                seen.push(*v);
                fmt_log(*v, x.0, x.1)
            };
            let chart = builder.build_cartesian_2d((x.0..x.1).log_scale(), y.0..y.1)?;
            draw_line_chart(chart, &env, &x_fmt, &y_fmt)
        } else {
            let x_step = nice_step(x.1 - x.0, 10);
            let x_scale = x.0.abs().max(x.1.abs());
            let x_fmt = move |v: &f64| fmt_num(*v, x_step, x_scale);
            let chart = builder.build_cartesian_2d(x.0..x.1, y.0..y.1)?;
            draw_line_chart(chart, &env, &x_fmt, &y_fmt)
        }
    })
}

/// What [`draw_line_chart`] needs besides the chart.
struct ChartEnv<'p> {
    plot: &'p LinePlot<'p>,
    lines: &'p [PreparedLine],
    bands: &'p [PreparedBand],
    has_data: bool,
    x: (f64, f64),
    y: (f64, f64),
    x_desc: &'p str,
    y_desc: &'p str,
    desc_size: f64,
}

/// Mesh, bands, lines, legend and the "no data" note, for a linear or log x axis.
fn draw_line_chart<'a, 'b: 'a, X>(
    mut chart: ChartContext<'a, BitMapBackend<'b>, Cartesian2d<X, RangedCoordf64>>,
    env: &ChartEnv,
    x_fmt: &dyn Fn(&f64) -> String,
    y_fmt: &dyn Fn(&f64) -> String,
) -> anyhow::Result<()>
where
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(env.x_desc)
        .y_desc(env.y_desc)
        .axis_desc_style(font(env.desc_size))
        .label_style(font(TICK_SIZE))
        .x_labels(10)
        .y_labels(8)
        .x_label_formatter(x_fmt)
        .y_label_formatter(y_fmt)
        .y_label_offset(text_shift(TICK_SIZE))
        .bold_line_style(RGBColor(222, 222, 222))
        .light_line_style(TRANSPARENT)
        .axis_style(BLACK.stroke_width(1))
        .draw()?;

    let shift = text_shift(LEGEND_SIZE);
    let mut entries = 0;
    for band in env.bands {
        let fill = band.colour.mix(0.22).filled();
        let anno =
            chart.draw_series(band.polygons.iter().map(|p| Polygon::new(p.clone(), fill)))?;
        if !band.label.is_empty() {
            let c = band.colour;
            let label = if band.polygons.is_empty() {
                format!("{} (no data)", band.label)
            } else {
                band.label.clone()
            };
            anno.label(label).legend(move |(x, y)| {
                Rectangle::new(
                    [(x, y - shift - 7), (x + 28, y - shift + 7)],
                    c.mix(0.3).filled(),
                )
            });
            entries += 1;
        }
    }
    for line in env.lines {
        let style = line.colour.stroke_width(2);
        let mut labelled = line.label.is_empty();
        let label = if line.segments.is_empty() {
            format!("{} (no data)", line.label)
        } else {
            line.label.clone()
        };
        let (c, dashed) = (line.colour, line.dashed);
        let legend = move |(x, y): (i32, i32)| {
            let y = y - shift;
            let (a, b) = if dashed { (11, 17) } else { (14, 14) };
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (a, 0)], c.stroke_width(2))
                + PathElement::new(vec![(b, 0), (28, 0)], c.stroke_width(2))
        };
        if line.segments.is_empty() && !labelled {
            chart
                .draw_series(LineSeries::new(Vec::<Pt>::new(), style))?
                .label(label.clone())
                .legend(legend);
            labelled = true;
        }
        for seg in &line.segments {
            let anno = if seg.len() == 1 {
                chart.draw_series(std::iter::once(Circle::new(
                    seg[0],
                    3,
                    line.colour.filled(),
                )))?
            } else if dashed {
                chart.draw_series(DashedLineSeries::new(seg.iter().copied(), 10, 7, style))?
            } else {
                // One element per segment: plotters turns a thick polyline into a single polygon,
                // which a zig-zag (noisy or decimated data) makes self-intersecting (holes, spikes).
                chart.draw_series(
                    seg.windows(2)
                        .map(|w| PathElement::new(vec![w[0], w[1]], style)),
                )?
            };
            if !labelled {
                anno.label(label.clone()).legend(legend);
                labelled = true;
            }
        }
        if !line.label.is_empty() {
            entries += 1;
        }
    }
    if entries > 0 {
        chart
            .configure_series_labels()
            .position(legend_corner(
                env.lines,
                env.x,
                env.y,
                env.plot.log_x,
                entries,
            ))
            .margin(10)
            .legend_area_size(36)
            .label_font(font(LEGEND_SIZE))
            .background_style(WHITE.mix(0.88))
            .border_style(RGBColor(120, 120, 120))
            .draw()?;
    }
    if !env.has_data {
        no_data_note(&chart.plotting_area().strip_coord_spec(), "no data")?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Heat-map panels.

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
mod tests {
    use super::*;
    use std::ops::Range;

    /// Distinct RGB colours in a buffer (capped).
    fn distinct_colours(buf: &[u8]) -> usize {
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
    fn dark_pixels(buf: &[u8], width: u32, rows: Range<u32>) -> usize {
        let w = width as usize * 3;
        buf[rows.start as usize * w..rows.end as usize * w]
            .chunks_exact(3)
            .filter(|p| p[0] < 80 && p[1] < 80 && p[2] < 80)
            .count()
    }

    /// The file is a PNG of a plausible size.
    fn check_png(path: &Path) {
        let bytes = std::fs::read(path).expect("plot written");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
        assert!(
            bytes.len() > 8_000,
            "{}: only {} bytes",
            path.display(),
            bytes.len()
        );
    }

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
    fn plot_text_renders_with_embedded_font() {
        let buf = render((300, 60), |root| {
            centred_text(root, "Hello 0123", bold(26.0), (150, 30))
        })
        .unwrap();
        assert!(dark_pixels(&buf, 300, 0..60) > 200, "no text pixels");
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

    fn velocity_panels(n: usize) -> Vec<Panel> {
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
}
