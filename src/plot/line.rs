//! Line plots ([`line_plot`]): lines, dashed lines and shaded bands, optional log x; non-finite
//! points are gaps and very long series are decimated.

use std::path::Path;

use anyhow::ensure;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::{
    axis_range, bold, centred_text, fit_text, fmt_log, fmt_num, font, nice_step, no_data_note,
    render, text_shift, usable, write_png, Extent, TITLE_SIZE,
};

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

const LINE_SIZE: (u32, u32) = (1000, 600);
/// Series with more points than this are decimated …
const MAX_POINTS: usize = 200_000;
/// … into this many buckets (min and max of each kept).
const DECIMATE_BUCKETS: usize = 1_500;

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

#[cfg(test)]
mod tests;
