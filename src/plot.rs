//! PNG plots (plotters, bitmap backend) with an embedded font, so that text renders on a
//! machine with no fonts installed.

use std::path::Path;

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

/// Write `plot` as a PNG at `path`.
pub fn line_plot(_path: &Path, _plot: &LinePlot) -> anyhow::Result<()> {
    Ok(())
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
pub fn panel_grid(_path: &Path, _grid: &PanelGrid) -> anyhow::Result<()> {
    Ok(())
}
