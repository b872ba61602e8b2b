//! The one drawing module of the `arcrl` figures, on `plotters`: learning curves ([`line_chart`]),
//! curves with a band over seeds ([`band_chart`]) and multi-panel scatter maps ([`scatter_panels`])
//! share the title, axis, tick and legend styles here, so every PNG the run command writes reads
//! the same way: a title, titled panels, labelled axes and a legend.
//!
//! Text is drawn with DejaVu Sans compiled into the binary (`deploy/assets/fonts`, with its
//! licence), so drawing needs no system font library and looks the same on every machine.

use anyhow::{bail, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::Path;
use std::sync::OnceLock;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Blue of the default palette (the first curve, the important factor).
pub const BLUE: Rgb = [31, 119, 180];
/// Orange of the default palette (the second curve, the secondary factor).
pub const ORANGE: Rgb = [255, 127, 14];
/// Green of the default palette (the third curve).
pub const GREEN: Rgb = [44, 160, 44];
/// Black: walls, the unperturbed state.
pub const BLACK_RGB: Rgb = [0, 0, 0];
/// Mid grey: the region's border.
pub const GREY: Rgb = [150, 150, 150];

const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// The font family every figure's text uses (the bundled DejaVu Sans, see [`register_font`]).
pub(crate) const FONT: &str = "sans-serif";
const TITLE_SIZE: u32 = 22;
const PANEL_TITLE_SIZE: u32 = 18;
const AXIS_SIZE: u32 = 16;
const TICK_SIZE: u32 = 13;
const LEGEND_SIZE: u32 = 15;
/// Height of a legend strip (px).
const LEGEND_STRIP: u32 = 34;

/// Registers the bundled font under the family plotters asks for; once per process, since the
/// registry is global and `ab_glyph` draws nothing without it.
pub(crate) fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).is_ok());
    if !ok {
        bail!("the bundled DejaVu Sans (deploy/assets/fonts/DejaVuSans.ttf) is not a valid font");
    }
    Ok(())
}

/// A plotters colour.
pub(crate) fn colour(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Black text of `size` px in the figures' font.
pub(crate) fn text(size: u32) -> TextStyle<'static> {
    (FONT, size).into_font().color(&BLACK)
}

/// How a legend entry is marked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Mark {
    /// A short line (a curve, a wall).
    Line,
    /// A dot (a cloud of points).
    Dot,
    /// A cross (a single marked point).
    Cross,
    /// A row of dots in these colours (points coloured by a colour map), in place of the entry's colour.
    Dots(Vec<Rgb>),
}

/// One legend entry: a mark in a colour and what it stands for.
#[derive(Debug, Clone)]
pub struct LegendEntry {
    /// What the mark stands for.
    pub label: String,
    /// Its colour.
    pub colour: Rgb,
    /// Its shape.
    pub mark: Mark,
}

impl LegendEntry {
    /// An entry marked `mark` in `colour`.
    pub fn new(label: impl Into<String>, colour: Rgb, mark: Mark) -> Self {
        Self { label: label.into(), colour, mark }
    }
}

/// Legend entries laid out in lines that fit `width`: each line's entries and their widths (px).
fn legend_lines<'e>(
    area: &DrawingArea<BitMapBackend, Shift>,
    entries: &'e [LegendEntry],
) -> Result<Vec<Vec<(&'e LegendEntry, i32)>>> {
    let style = text(LEGEND_SIZE);
    let width = area.dim_in_pixel().0 as i32;
    let mut lines: Vec<Vec<(&LegendEntry, i32)>> = vec![vec![]];
    let mut used = 0;
    for e in entries {
        let w = legend_mark_width(&e.mark) + 6 + area.estimate_text_size(&e.label, &style)?.0 as i32;
        let last = lines.last_mut().expect("at least one line");
        if !last.is_empty() && used + LEGEND_SPACE + w > width {
            lines.push(vec![(e, w)]);
            used = w;
        } else {
            used += if last.is_empty() { w } else { LEGEND_SPACE + w };
            last.push((e, w));
        }
    }
    Ok(lines)
}

/// Horizontal space between legend entries (px).
const LEGEND_SPACE: i32 = 26;
/// Width of a legend entry's line or mark (px).
const LEGEND_MARK: i32 = 22;

fn legend_mark_width(m: &Mark) -> i32 {
    if let Mark::Dots(c) = m {
        10 * c.len() as i32
    } else {
        LEGEND_MARK
    }
}

/// The height a legend of `entries` needs in `area`: one strip per line of entries.
fn legend_height(area: &DrawingArea<BitMapBackend, Shift>, entries: &[LegendEntry]) -> Result<u32> {
    Ok(LEGEND_STRIP * legend_lines(area, entries)?.len() as u32)
}

/// Draws `entries` centred in `area`, in as many lines as they need (see [`legend_height`]).
fn legend_strip(area: &DrawingArea<BitMapBackend, Shift>, entries: &[LegendEntry]) -> Result<()> {
    let style = text(LEGEND_SIZE);
    let w = area.dim_in_pixel().0 as i32;
    for (row, line) in legend_lines(area, entries)?.iter().enumerate() {
        let total: i32 = line.iter().map(|(_, w)| w).sum::<i32>() + LEGEND_SPACE * (line.len() as i32 - 1);
        let (mut x, y) =
            ((w - total).max(0) / 2, (LEGEND_STRIP as i32) * row as i32 + LEGEND_STRIP as i32 / 2);
        for (e, width) in line {
            let c = colour(e.colour);
            match &e.mark {
                Mark::Line => {
                    area.draw(&PathElement::new(vec![(x, y), (x + LEGEND_MARK, y)], c.stroke_width(3)))?
                }
                Mark::Dot => area.draw(&Circle::new((x + LEGEND_MARK / 2, y), 5, c.filled()))?,
                Mark::Cross => area.draw(&Cross::new((x + LEGEND_MARK / 2, y), 6, c.stroke_width(3)))?,
                Mark::Dots(cs) => {
                    for (i, &d) in cs.iter().enumerate() {
                        area.draw(&Circle::new((x + 5 + 10 * i as i32, y), 4, colour(d).filled()))?;
                    }
                }
            }
            let x_text = x + legend_mark_width(&e.mark) + 6;
            area.draw_text(&e.label, &style.pos(Pos::new(HPos::Left, VPos::Center)), (x_text, y))?;
            x += width + LEGEND_SPACE;
        }
    }
    Ok(())
}

/// The tick labels of an axis over `range`: one format for every tick of the axis (scientific
/// for very large or small magnitudes, else as many decimals as the tick spacing needs), so
/// neighbouring ticks never mix `0.01` with `9.0e-3`.
fn tick_format(range: &std::ops::Range<f64>) -> impl Fn(&f64) -> String {
    let magnitude = range.start.abs().max(range.end.abs());
    let scientific = magnitude != 0.0 && !(1e-2..1e5).contains(&magnitude);
    // About six ticks: one more decimal than the spacing's leading digit needs, trailing zeros cut.
    let spacing = ((range.end - range.start) / 6.0).max(f64::MIN_POSITIVE);
    let decimals = ((-spacing.log10()).ceil() + 1.0).clamp(0.0, 8.0) as usize;
    move |&v| {
        if scientific {
            return format!("{v:.1e}");
        }
        let s = format!("{v:.decimals$}");
        let s = if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.') } else { &s };
        if s == "-0" {
            "0".to_string()
        } else {
            s.to_string()
        }
    }
}

/// Tick labels with as many decimals as the spacing of about six ticks over `range` needs (at
/// most 4, never scientific): metres on a map.
pub(crate) fn decimal_ticks(range: &std::ops::Range<f64>) -> impl Fn(&f64) -> String {
    let spacing = ((range.end - range.start) / 6.0).max(1e-9);
    let decimals = (-spacing.log10()).ceil().clamp(0.0, 4.0) as usize;
    move |&v| {
        let s = format!("{v:.decimals$}");
        if s.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
            "0".to_string()
        } else {
            s
        }
    }
}

/// The smallest box `(x0, x1, y0, y1)` holding the finite `points`; None when there are none.
pub(crate) fn bounding_box(points: impl Iterator<Item = (f64, f64)>) -> Option<(f64, f64, f64, f64)> {
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for (x, y) in points.filter(|(x, y)| x.is_finite() && y.is_finite()) {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    (x0 <= x1).then_some((x0, x1, y0, y1))
}

/// The smallest box holding `points`, widened by 5 % (and to a unit span if it is a point), so
/// nothing sits on the frame.
fn bounds(points: impl Iterator<Item = (f64, f64)>) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (x0, x1, y0, y1) = bounding_box(points).unwrap_or((0.0, 1.0, 0.0, 1.0));
    let pad = |lo: f64, hi: f64| {
        let m = if hi - lo < 1e-12 { 0.5 } else { 0.05 * (hi - lo) };
        lo - m..hi + m
    };
    (pad(x0, x1), pad(y0, y1))
}

/// Widens the shorter side of `(xs, ys)` so one unit is as many pixels on both axes of a plot
/// area of `(w, h)` pixels: distances in the picture are then distances in the space drawn.
pub(crate) fn equal_aspect(
    (xs, ys): (std::ops::Range<f64>, std::ops::Range<f64>),
    (w, h): (u32, u32),
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let per_px = ((xs.end - xs.start) / w.max(1) as f64).max((ys.end - ys.start) / h.max(1) as f64);
    let widen = |r: std::ops::Range<f64>, px: u32| {
        let (mid, half) = ((r.start + r.end) / 2.0, per_px * px as f64 / 2.0);
        mid - half..mid + half
    };
    (widen(xs, w), widen(ys, h))
}

/// The frame around a chart's plotting area (px): margins and the room for tick labels and axis
/// names below (`x_label_area`) and to the left (`y_label_area`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Frame {
    /// Margin on the top, left and bottom.
    pub margin: u32,
    /// Margin on the right.
    pub margin_right: u32,
    /// Height of the x axis's labels.
    pub x_label_area: u32,
    /// Width of the y axis's labels.
    pub y_label_area: u32,
}

impl Frame {
    /// A chart builder on `area` with this frame.
    pub(crate) fn on<'a, 'b>(
        self,
        area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    ) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
        let mut b = ChartBuilder::on(area);
        b.margin(self.margin)
            .margin_right(self.margin_right)
            .x_label_area_size(self.x_label_area)
            .y_label_area_size(self.y_label_area);
        b
    }
}

/// The frame every chart of this module shares.
const CHART_FRAME: Frame = Frame { margin: 12, margin_right: 24, x_label_area: 46, y_label_area: 72 };

/// The axes every chart shares: a margin, room for tick labels and axis names.
fn chart_builder<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
) -> ChartBuilder<'a, 'b, BitMapBackend<'b>> {
    CHART_FRAME.on(area)
}

/// A chart on `area` in `frame` showing `extent` at equal aspect ([`equal_aspect`]).
pub(crate) fn equal_aspect_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    frame: Frame,
    extent: (std::ops::Range<f64>, std::ops::Range<f64>),
) -> Result<ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>> {
    // A chart built only to measure its plotting area: builders draw nothing without a caption.
    let px = frame.on(area).build_cartesian_2d(0.0..1.0, 0.0..1.0)?.plotting_area().dim_in_pixel();
    let (xs, ys) = equal_aspect(extent, px);
    Ok(frame.on(area).build_cartesian_2d(xs, ys)?)
}

/// How a chart's grid, ticks and axis names look.
pub(crate) struct Mesh<'a> {
    /// Name of the horizontal axis.
    pub x_label: &'a str,
    /// Name of the vertical axis.
    pub y_label: &'a str,
    /// About how many ticks each axis has.
    pub ticks: usize,
    /// Text size of the tick labels and of the axis names (px).
    pub font: (u32, u32),
    /// Grey level of the grid's lines at the ticks and, if drawn, of the light lines between.
    pub grey: (u8, Option<u8>),
}

impl Mesh<'_> {
    /// The mesh of this module's charts, with `x_label` and `y_label`.
    fn of<'a>(x_label: &'a str, y_label: &'a str) -> Mesh<'a> {
        Mesh { x_label, y_label, ticks: 6, font: (TICK_SIZE, AXIS_SIZE), grey: (225, None) }
    }

    /// Draws the grid, ticks and axis names of `chart`, the tick labels by `x_tick` and `y_tick`.
    pub(crate) fn draw(
        &self,
        chart: &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
        x_tick: &dyn Fn(&f64) -> String,
        y_tick: &dyn Fn(&f64) -> String,
    ) -> Result<()> {
        let grey = |g: u8| RGBColor(g, g, g);
        let mut mesh = chart.configure_mesh();
        mesh.x_desc(self.x_label)
            .y_desc(self.y_label)
            .x_label_formatter(x_tick)
            .y_label_formatter(y_tick)
            .x_labels(self.ticks)
            .y_labels(self.ticks)
            .max_light_lines(1)
            .bold_line_style(grey(self.grey.0));
        if let Some(light) = self.grey.1 {
            mesh.light_line_style(grey(light));
        }
        mesh.axis_style(grey(60))
            .label_style(text(self.font.0).color(&grey(70)))
            .axis_desc_style(text(self.font.1))
            .draw()?;
        Ok(())
    }
}

/// Draws the grid, ticks and axis names of `chart`.
fn draw_axes<'a, 'b>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    x_label: &str,
    y_label: &str,
) -> Result<()> {
    let (x_tick, y_tick) = (tick_format(&chart.x_range()), tick_format(&chart.y_range()));
    Mesh::of(x_label, y_label).draw(chart, &x_tick, &y_tick)
}

/// A white PNG canvas of `size` at `path` (the whole picture, to `present` when done) and the
/// part of it under `title`, in text of `title_size` px.
pub(crate) fn titled_canvas<'a>(
    path: &'a Path,
    size: (u32, u32),
    title: &str,
    title_size: u32,
) -> Result<(DrawingArea<BitMapBackend<'a>, Shift>, DrawingArea<BitMapBackend<'a>, Shift>)> {
    register_font()?;
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE)?;
    let body = root.margin(6, 4, 4, 4).titled(title, text(title_size))?;
    Ok((root, body))
}

/// One line of a chart: a name (for the legend), a colour and its points.
#[derive(Debug, Clone)]
pub struct Series<P> {
    /// Legend name.
    pub name: String,
    /// Line colour (of a [`Band`], the shading is a light tint of it).
    pub colour: Rgb,
    /// Points in drawing order.
    pub points: Vec<P>,
}

/// One learning curve: its (x, y) points.
pub type Curve = Series<(f64, f64)>;

/// A chart of lines: titled, axes named, one legend entry per line that has points.
#[derive(Debug, Clone)]
pub struct Chart<'a, L> {
    /// Title above the chart (of a [`BandChart`], say what the band is, e.g. "± 1 sd over 3 seeds").
    pub title: &'a str,
    /// Name of the horizontal axis.
    pub x_label: &'a str,
    /// Name of the vertical axis (with its unit).
    pub y_label: &'a str,
    /// The lines; empty ones are left out of the legend.
    pub lines: &'a [L],
}

/// A line chart of [`Curve`]s.
pub type LineChart<'a> = Chart<'a, Curve>;

/// Size of a line chart (px).
const LINE_CHART: (u32, u32) = (800, 480);

/// Draws `chart` to the PNG `path`.
pub fn line_chart(path: &Path, chart: &LineChart) -> Result<()> {
    let (root, body) = titled_canvas(path, LINE_CHART, chart.title, TITLE_SIZE)?;
    let curves: Vec<&Curve> = chart.lines.iter().filter(|c| !c.points.is_empty()).collect();
    let entries: Vec<LegendEntry> =
        curves.iter().map(|c| LegendEntry::new(&c.name, c.colour, Mark::Line)).collect();
    let (legend, plot) = body.split_vertically(legend_height(&body, &entries)?);
    let (xs, ys) = bounds(curves.iter().flat_map(|c| c.points.iter().copied()));
    let mut ctx = chart_builder(&plot).build_cartesian_2d(xs, ys)?;
    draw_axes(&mut ctx, chart.x_label, chart.y_label)?;
    for (i, c) in curves.iter().enumerate() {
        // Each curve a pixel narrower than the one before, so curves that coincide stay visible.
        let style = colour(c.colour).stroke_width(2 + (curves.len() - 1 - i) as u32);
        ctx.draw_series(LineSeries::new(c.points.iter().copied(), style))?;
        // A lone point draws no line: mark it.
        if let [p] = c.points[..] {
            ctx.draw_series(std::iter::once(Circle::new(p, 4, colour(c.colour).filled())))?;
        }
    }
    legend_strip(&legend, &entries)?;
    root.present()?;
    Ok(())
}

/// Ten distinguishable colours (matplotlib's "tab10"; [`BLUE`], [`ORANGE`] and [`GREEN`] first),
/// for charts with one curve per method, where the count is not known in advance.
pub const PALETTE: [Rgb; 10] = [
    BLUE,
    ORANGE,
    GREEN,
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// One point of a [`Band`]: where the line is, and how far the shading reaches below and above it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    /// Horizontal position.
    pub x: f64,
    /// The line (e.g. the mean over seeds).
    pub y: f64,
    /// Lower edge of the shading (e.g. mean − one standard deviation).
    pub low: f64,
    /// Upper edge of the shading (e.g. mean + one standard deviation).
    pub high: f64,
}

/// A curve with a shaded band around it: a mean over seeds and its spread, so that a reader sees
/// whether two methods differ by more than their seeds do.
pub type Band = Series<BandPoint>;

/// A line chart of [`Band`]s.
pub type BandChart<'a> = Chart<'a, Band>;

/// Draws `chart` to the PNG `path`: every band's shading first, then every line over them, so
/// no shading hides another method's line. A band of one point is drawn as a dot with an error bar.
pub fn band_chart(path: &Path, chart: &BandChart) -> Result<()> {
    let (root, body) = titled_canvas(path, LINE_CHART, chart.title, TITLE_SIZE)?;
    let finite = |p: &&BandPoint| [p.x, p.y, p.low, p.high].iter().all(|v| v.is_finite());
    let bands: Vec<(&Band, Vec<BandPoint>)> = chart
        .lines
        .iter()
        .map(|b| (b, b.points.iter().filter(finite).copied().collect::<Vec<_>>()))
        .filter(|(_, p)| !p.is_empty())
        .collect();
    let entries: Vec<LegendEntry> =
        bands.iter().map(|(b, _)| LegendEntry::new(&b.name, b.colour, Mark::Line)).collect();
    let (legend, plot) = body.split_vertically(legend_height(&body, &entries)?);
    let (xs, ys) = bounds(
        bands.iter().flat_map(|(_, ps)| ps.iter().flat_map(|p| [(p.x, p.low), (p.x, p.high), (p.x, p.y)])),
    );
    let mut ctx = chart_builder(&plot).build_cartesian_2d(xs, ys)?;
    draw_axes(&mut ctx, chart.x_label, chart.y_label)?;
    for (b, ps) in &bands {
        if ps.len() >= 2 {
            let outline: Vec<(f64, f64)> =
                ps.iter().map(|p| (p.x, p.high)).chain(ps.iter().rev().map(|p| (p.x, p.low))).collect();
            ctx.draw_series(std::iter::once(Polygon::new(outline, colour(b.colour).mix(0.2).filled())))?;
        } else {
            let p = ps[0];
            let bar = PathElement::new(vec![(p.x, p.low), (p.x, p.high)], colour(b.colour).stroke_width(2));
            ctx.draw_series(std::iter::once(bar))?;
        }
    }
    for (i, (b, ps)) in bands.iter().enumerate() {
        // As in `line_chart`: each line a pixel narrower than the one before, so coinciding ones stay visible.
        let style = colour(b.colour).stroke_width(2 + (bands.len() - 1 - i) as u32);
        ctx.draw_series(LineSeries::new(ps.iter().map(|p| (p.x, p.y)), style))?;
        if let [p] = ps[..] {
            ctx.draw_series(std::iter::once(Circle::new((p.x, p.y), 4, colour(b.colour).filled())))?;
        }
    }
    legend_strip(&legend, &entries)?;
    root.present()?;
    Ok(())
}

/// A polyline drawn over a scatter panel (a wall, the region's border, or their image under φ).
#[derive(Debug, Clone)]
pub struct Polyline {
    /// Vertices in order.
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub colour: Rgb,
    /// Line width (px).
    pub width: u32,
}

/// One scatter panel: coloured points, lines over them, and marked points on top.
#[derive(Debug, Clone, Default)]
pub struct ScatterPanel {
    /// Panel title (which representation, and its number).
    pub title: String,
    /// Name of the horizontal axis.
    pub x_label: String,
    /// Name of the vertical axis.
    pub y_label: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
    /// The colour of each point (same length as `points`).
    pub colours: Vec<Rgb>,
    /// Lines drawn over the points.
    pub lines: Vec<Polyline>,
    /// Points marked with a black cross on top of everything.
    pub marked: Vec<(f64, f64)>,
}

/// Side of one square scatter panel (px).
const PANEL_SIDE: u32 = 460;

/// Draws `panels` side by side under `title`, same scale on both axes of each (so distances in
/// the picture are distances in that space), with one legend strip under them; writes the PNG
/// `path`.
pub fn scatter_panels(
    path: &Path,
    title: &str,
    panels: &[ScatterPanel],
    legend: &[LegendEntry],
) -> Result<()> {
    let size = (PANEL_SIDE * panels.len().max(1) as u32, PANEL_SIDE + 2 * LEGEND_STRIP + 10);
    let (root, body) = titled_canvas(path, size, title, TITLE_SIZE)?;
    let (plots, key) = body.split_vertically(body.dim_in_pixel().1 - LEGEND_STRIP);
    for (panel, area) in panels.iter().zip(plots.split_evenly((1, panels.len().max(1)))) {
        let area = area.titled(&panel.title, text(PANEL_TITLE_SIZE))?;
        let drawn =
            panel.points.iter().chain(panel.lines.iter().flat_map(|l| &l.points)).chain(&panel.marked);
        let mut ctx = equal_aspect_chart(&area, CHART_FRAME, bounds(drawn.copied()))?;
        draw_axes(&mut ctx, &panel.x_label, &panel.y_label)?;
        ctx.draw_series(
            panel.points.iter().zip(&panel.colours).map(|(&p, &c)| Circle::new(p, 2, colour(c).filled())),
        )?;
        for l in &panel.lines {
            ctx.draw_series(LineSeries::new(
                l.points.iter().copied(),
                colour(l.colour).stroke_width(l.width),
            ))?;
        }
        ctx.draw_series(panel.marked.iter().map(|&p| Cross::new(p, 7, BLACK.stroke_width(3))))?;
    }
    legend_strip(&key, legend)?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_are_short_and_alike_on_one_axis() {
        let kl = tick_format(&(0.0068..0.0103));
        assert_eq!([0.007, 0.0075, 0.01].map(|v| kl(&v)), ["0.007", "0.0075", "0.01"]);
        let ret = tick_format(&(-42.0..-8.0));
        assert_eq!([-40.0, -25.0, 0.0, -0.0].map(|v| ret(&v)), ["-40", "-25", "0", "0"]);
        assert_eq!(tick_format(&(0.0..2e-5))(&1e-5), "1.0e-5");
        assert_eq!(tick_format(&(0.0..3e6))(&2.5e6), "2.5e6");
    }

    #[test]
    fn equal_aspect_gives_both_axes_one_scale() {
        let (xs, ys) = equal_aspect((0.0..1.0, 0.0..4.0), (400, 200));
        let (sx, sy) = ((xs.end - xs.start) / 400.0, (ys.end - ys.start) / 200.0);
        assert!((sx - sy).abs() < 1e-12 && (ys.end - ys.start - 4.0).abs() < 1e-12);
        assert!(((xs.start + xs.end) / 2.0 - 0.5).abs() < 1e-12, "widened about its middle");
    }

    #[test]
    fn charts_are_written_with_text() {
        let dir = tempfile::tempdir().unwrap();
        let curve = Curve { name: "φ loss".into(), colour: BLUE, points: vec![(0.0, 1.0), (1.0, 0.5)] };
        let path = dir.path().join("c.png");
        line_chart(&path, &LineChart { title: "t", x_label: "x", y_label: "y", lines: &[curve] }).unwrap();
        let panel = ScatterPanel {
            title: "ARC".into(),
            points: vec![(0.0, 0.0), (1.0, 2.0)],
            colours: vec![BLUE, ORANGE],
            marked: vec![(0.5, 0.5)],
            ..Default::default()
        };
        let maps = dir.path().join("m.png");
        scatter_panels(&maps, "maps", &[panel], &[LegendEntry::new("wall", BLACK_RGB, Mark::Line)]).unwrap();
        for p in [path, maps] {
            assert!(std::fs::metadata(&p).unwrap().len() > 1000, "{} is empty", p.display());
        }
    }

    #[test]
    fn band_charts_are_written_with_their_shading() {
        let dir = tempfile::tempdir().unwrap();
        let point = |x: f64, y: f64| BandPoint { x, y, low: y - 0.1, high: y + 0.1 };
        let bands = [
            Band { name: "arc".into(), colour: PALETTE[0], points: vec![point(1.0, 0.2), point(2.0, 0.6)] },
            Band { name: "one seed, one point".into(), colour: PALETTE[1], points: vec![point(2.0, 0.4)] },
            Band { name: "empty".into(), colour: PALETTE[2], points: vec![] },
        ];
        let path = dir.path().join("b.png");
        let chart =
            BandChart { title: "success, mean ± 1 sd", x_label: "iteration", y_label: "s", lines: &bands };
        band_chart(&path, &chart).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() > 1000);
    }
}
