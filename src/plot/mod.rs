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
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{register_font, FontStyle};

mod line;
mod panels;

pub use line::{line_plot, Band, LinePlot, Series};
pub use panels::{panel_grid, Panel, PanelGrid};

// ---------------------------------------------------------------------------------------
// Fonts, rendering and PNG output.

/// Font family every text of these plots uses (also plotters' default family).
const FAMILY: &str = "sans-serif";
static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
static DEJAVU_SANS_BOLD: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-Bold.ttf");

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

/// Title text size (px) of both kinds of figure.
const TITLE_SIZE: f64 = 26.0;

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

#[cfg(test)]
mod tests;
