//! 2D embedding pictures (PNG and SVG).
//!
//! Every picture is drawn by one function generic over the plotters backend,
//! so the PNG and the SVG of a plot always show the same thing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

/// Why a picture could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters failed (file not writable, font problem, ...).
    #[error("drawing {}: {message}", path.display())]
    Draw {
        /// The file being written.
        path: PathBuf,
        /// plotters' error, as text (its error types are generic per backend).
        message: String,
    },
    /// Nothing to draw.
    #[error("nothing to draw: {0}")]
    Empty(String),
    /// Two inputs that must be the same length are not.
    #[error("length mismatch: {left} has {left_len} entries but {right} has {right_len}")]
    LengthMismatch {
        /// Name of the first input.
        left: String,
        /// Its length.
        left_len: usize,
        /// Name of the input it must match.
        right: String,
        /// Its length.
        right_len: usize,
    },
    /// An element names a vertex the mesh does not have.
    #[error("{what} {index} uses vertex {vertex}, but there are only {vertices} vertices")]
    IndexOutOfRange {
        /// "face" or "outline edge".
        what: &'static str,
        /// Which element.
        index: usize,
        /// The vertex id it uses.
        vertex: u32,
        /// How many vertices there are.
        vertices: usize,
    },
    /// Coordinates too large to lay out (the range overflows).
    #[error("coordinates out of range: {0}")]
    BadRange(String),
}

impl PlotError {
    pub(crate) fn draw(path: &Path, e: impl std::fmt::Display) -> Self {
        PlotError::Draw { path: path.to_path_buf(), message: e.to_string() }
    }
}

/// Registers the embedded DejaVu Sans as "sans-serif" with plotters (once per
/// process). plotters' ab_glyph text backend knows no system fonts, so every
/// drawing function calls this before any text is drawn.
pub fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // DejaVu is a valid TTF; a failure would only show as missing text.
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Viridis-like sequential colormap: `t` in 0..=1 goes dark purple, blue,
/// green, yellow with luminance rising throughout. Values outside are
/// clamped; NaN gives the low end.
pub fn viridis(t: f64) -> (u8, u8, u8) {
    // matplotlib's viridis sampled at eighths; linear in between is within a
    // few levels of the real map.
    const ANCHORS: [(f64, f64, f64); 9] = [
        (68.0, 1.0, 84.0),
        (71.0, 44.0, 122.0),
        (59.0, 82.0, 139.0),
        (44.0, 114.0, 142.0),
        (33.0, 145.0, 140.0),
        (39.0, 173.0, 129.0),
        (94.0, 201.0, 98.0),
        (170.0, 220.0, 50.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (ANCHORS.len() - 1) as f64;
    let i = (x.floor() as usize).min(ANCHORS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (ANCHORS[i], ANCHORS[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * f).round().clamp(0.0, 255.0) as u8;
    (mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Categorical colours (Tableau 10 without its grey, which means "no branch").
const PALETTE: [(u8, u8, u8); 9] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
];

/// Colour for "no branch".
const NO_BRANCH: RGBColor = RGBColor(150, 150, 150);

/// The `i`th categorical colour; repeats after nine.
pub fn category_colour(i: usize) -> (u8, u8, u8) {
    PALETTE[i % PALETTE.len()]
}

fn rgb((r, g, b): (u8, u8, u8)) -> RGBColor {
    RGBColor(r, g, b)
}

/// One run's trajectory through the 2D embedding.
#[derive(Clone, Debug)]
pub struct Trajectory {
    /// Run name (shown when highlighted).
    pub run: String,
    /// Deformation branch the run was assigned to, if any.
    pub branch: Option<usize>,
    /// Timestep of each point.
    pub steps: Vec<usize>,
    /// Embedding of each timestep, in step order.
    pub points: Vec<[f64; 2]>,
}

/// What [`write_embedding`] draws.
#[derive(Clone, Copy, Debug)]
pub struct EmbeddingPlot<'a> {
    /// Picture title.
    pub title: &'a str,
    /// Horizontal axis label.
    pub x_label: &'a str,
    /// Vertical axis label.
    pub y_label: &'a str,
    /// One trajectory per run, coloured by its branch.
    pub trajectories: &'a [Trajectory],
    /// A run drawn on top, thicker, e.g. an alert. A name matching no run is
    /// ignored.
    pub highlight: Option<&'a str>,
}

/// Picture size of [`write_embedding`].
const EMBEDDING_SIZE: (u32, u32) = (1400, 650);
/// Picture size of [`write_lines`].
const LINES_SIZE: (u32, u32) = (1000, 600);

/// Axis range of the finite values in `it` with a 5% margin; a degenerate
/// range (all values equal) is widened around its value.
fn padded_range(it: impl Iterator<Item = f64>) -> Result<(f64, f64), PlotError> {
    let (lo, hi) =
        it.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return Err(PlotError::Empty("no finite points".into()));
    }
    let span = hi - lo;
    let (lo, hi) = if span > 1e-12 * lo.abs().max(hi.abs()) && span > f64::MIN_POSITIVE {
        (lo - 0.05 * span, hi + 0.05 * span)
    } else {
        let half = if lo.abs() > 0.0 { 0.1 * lo.abs() } else { 1.0 };
        (lo - half, hi + half)
    };
    if !(lo.is_finite() && hi.is_finite() && (hi - lo).is_finite()) {
        return Err(PlotError::BadRange(format!("{lo} .. {hi}")));
    }
    Ok((lo, hi))
}

/// Splits a polyline at non-finite points, so lines never jump through them.
fn finite_pieces(points: &[[f64; 2]]) -> impl Iterator<Item = &[[f64; 2]]> {
    points.split(|p| !(p[0].is_finite() && p[1].is_finite())).filter(|s| !s.is_empty())
}

fn finite(p: &[f64; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

/// Ranges and groupings computed once for both output formats.
struct Prepared<'a> {
    x: (f64, f64),
    y: (f64, f64),
    steps: (f64, f64),
    /// Branch (None last) → its runs.
    branches: Vec<(Option<usize>, Vec<&'a Trajectory>)>,
    highlight: Option<&'a Trajectory>,
}

fn prepare<'a>(plot: &EmbeddingPlot<'a>) -> Result<Prepared<'a>, PlotError> {
    if plot.trajectories.is_empty() {
        return Err(PlotError::Empty("no trajectories".into()));
    }
    for t in plot.trajectories {
        if t.steps.len() != t.points.len() {
            return Err(PlotError::LengthMismatch {
                left: format!("run {:?} steps", t.run),
                left_len: t.steps.len(),
                right: "its points".into(),
                right_len: t.points.len(),
            });
        }
    }
    let all = || plot.trajectories.iter().flat_map(|t| t.points.iter()).filter(|p| finite(p));
    let x = padded_range(all().map(|p| p[0]))?;
    let y = padded_range(all().map(|p| p[1]))?;
    let (s0, s1) = plot
        .trajectories
        .iter()
        .flat_map(|t| t.steps.iter().zip(&t.points))
        .filter(|(_, p)| finite(p))
        .fold((usize::MAX, 0), |(lo, hi), (&s, _)| (lo.min(s), hi.max(s)));
    let mut grouped: BTreeMap<(bool, usize), Vec<&Trajectory>> = BTreeMap::new();
    for t in plot.trajectories {
        // (is None, id) sorts the branches by id with "no branch" last.
        grouped.entry((t.branch.is_none(), t.branch.unwrap_or(0))).or_default().push(t);
    }
    let branches = grouped.into_iter().map(|((none, id), runs)| (if none { None } else { Some(id) }, runs)).collect();
    let highlight = plot.highlight.and_then(|h| plot.trajectories.iter().find(|t| t.run == h));
    Ok(Prepared { x, y, steps: (s0 as f64, s1 as f64), branches, highlight })
}

/// Axis tick label: as many decimals as the range needs, no "-0.0".
fn tick_label(v: f64, (lo, hi): (f64, f64)) -> String {
    let span = hi - lo;
    let v = if v.abs() <= 1e-9 * span { 0.0 } else { v };
    let big = lo.abs().max(hi.abs());
    if big >= 1e5 || (span < 1e-4 && big > 0.0) {
        return format!("{v:.2e}");
    }
    let decimals = (1.0 - span.log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{v:.decimals$}")
}

fn branch_colour(b: Option<usize>) -> RGBColor {
    b.map_or(NO_BRANCH, |b| rgb(category_colour(b)))
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}

fn step_fraction(step: usize, (s0, s1): (f64, f64)) -> f64 {
    if s1 > s0 {
        (step as f64 - s0) / (s1 - s0)
    } else {
        0.5
    }
}

/// The highlighted run: a thick black line and ringed points, on top.
fn draw_highlight<DB: DrawingBackend, F>(
    chart: &mut ChartContext<
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    t: &Trajectory,
    fill: F,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    F: Fn(usize) -> RGBColor,
{
    for piece in finite_pieces(&t.points) {
        chart.draw_series(LineSeries::new(piece.iter().map(|p| (p[0], p[1])), BLACK.stroke_width(3)))?;
    }
    let pts: Vec<_> = t.steps.iter().zip(&t.points).filter(|(_, p)| finite(p)).collect();
    chart.draw_series(pts.iter().map(|(&s, p)| Circle::new((p[0], p[1]), 6, fill(s).filled())))?;
    chart
        .draw_series(pts.iter().map(|(_, p)| Circle::new((p[0], p[1]), 6, BLACK.stroke_width(2))))?
        .label(format!("{} (highlighted)", t.run))
        .legend(|(x, y)| Circle::new((x, y), 5, BLACK.stroke_width(2)));
    Ok(())
}

fn draw_embedding<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    plot: &EmbeddingPlot,
    p: &Prepared,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let body = root.titled(plot.title, ("sans-serif", 26))?;
    let (w, _) = body.dim_in_pixel();
    let (left, right) = body.split_horizontally(w / 2);
    let (lw, _) = left.dim_in_pixel();
    let (left, bar) = left.split_horizontally(lw.saturating_sub(100));

    let new_chart = |area, caption: &str| {
        ChartBuilder::on(area)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(65)
            .build_cartesian_2d(p.x.0..p.x.1, p.y.0..p.y.1)
    };
    let (fx, fy) = (|v: &f64| tick_label(*v, p.x), |v: &f64| tick_label(*v, p.y));
    let mesh = |chart: &mut ChartContext<DB, _>| {
        chart
            .configure_mesh()
            .x_desc(plot.x_label)
            .y_desc(plot.y_label)
            .x_label_formatter(&fx)
            .y_label_formatter(&fy)
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(225, 225, 225))
            .draw()
    };

    // Left: by timestep.
    let mut chart = new_chart(&left, "coloured by timestep")?;
    mesh(&mut chart)?;
    let line = RGBColor(120, 120, 120).mix(0.45);
    for t in plot.trajectories {
        for piece in finite_pieces(&t.points) {
            chart.draw_series(LineSeries::new(piece.iter().map(|q| (q[0], q[1])), line.stroke_width(1)))?;
        }
    }
    let step_colour = |s: usize| rgb(viridis(step_fraction(s, p.steps)));
    for t in plot.trajectories {
        chart.draw_series(
            t.steps
                .iter()
                .zip(&t.points)
                .filter(|(_, q)| finite(q))
                .map(|(&s, q)| Circle::new((q[0], q[1]), 3, step_colour(s).filled())),
        )?;
    }
    if let Some(h) = p.highlight {
        draw_highlight(&mut chart, h, step_colour)?;
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }

    // The colour bar, aligned with the plotting area just drawn.
    let (_, plot_y) = chart.plotting_area().get_pixel_range();
    let (_, bar_y) = bar.get_pixel_range();
    let spread = p.steps.1 > p.steps.0;
    let (s0, s1) = if spread { p.steps } else { (p.steps.0 - 0.5, p.steps.0 + 0.5) };
    // Only whole steps that occur get a label (no "3, 3, 3" on a short range).
    let (lo, hi) = p.steps;
    let step_label = move |v: &f64| {
        let r = v.round();
        if (v - r).abs() < 1e-6 && r >= lo && r <= hi {
            format!("{r:.0}")
        } else {
            String::new()
        }
    };
    let mut cb = ChartBuilder::on(&bar)
        .margin_top((plot_y.start - bar_y.start).max(0) as u32)
        .margin_bottom((bar_y.end - plot_y.end).max(0) as u32)
        .margin_left(8)
        .set_label_area_size(LabelAreaPosition::Right, 60)
        .build_cartesian_2d(0.0..1.0, s0..s1)?;
    cb.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_desc("timestep")
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .y_label_formatter(&step_label)
        .draw()?;
    const BINS: usize = 128;
    cb.draw_series((0..BINS).map(|i| {
        let (a, b) = (i as f64 / BINS as f64, (i + 1) as f64 / BINS as f64);
        // One step only: every point has the middle colour, so the bar too.
        let c = rgb(viridis(if spread { (a + b) / 2.0 } else { 0.5 }));
        Rectangle::new([(0.0, s0 + a * (s1 - s0)), (1.0, s0 + b * (s1 - s0))], c.filled())
    }))?;

    // Right: by branch.
    let mut chart = new_chart(&right, "coloured by branch")?;
    mesh(&mut chart)?;
    for (b, runs) in &p.branches {
        let line = branch_colour(*b).mix(0.4);
        for t in runs {
            for piece in finite_pieces(&t.points) {
                chart.draw_series(LineSeries::new(piece.iter().map(|q| (q[0], q[1])), line.stroke_width(1)))?;
            }
        }
    }
    for (b, runs) in &p.branches {
        let c = branch_colour(*b);
        let name = match b {
            Some(b) => format!("branch {b} ({} run{})", runs.len(), plural(runs.len())),
            None => format!("no branch ({} run{})", runs.len(), plural(runs.len())),
        };
        chart
            .draw_series(
                runs.iter()
                    .flat_map(|t| t.points.iter())
                    .filter(|q| finite(q))
                    .map(|q| Circle::new((q[0], q[1]), 3, c.filled())),
            )?
            .label(name)
            .legend(move |(x, y)| Circle::new((x, y), 4, c.filled()));
    }
    if let Some(h) = p.highlight {
        draw_highlight(&mut chart, h, |_| branch_colour(h.branch))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Runs the drawing for each requested file (PNG, SVG) of `size` pixels.
fn write_both<F, G>(
    png: Option<&Path>,
    svg: Option<&Path>,
    size: (u32, u32),
    draw_png: F,
    draw_svg: G,
) -> Result<(), PlotError>
where
    F: FnOnce(
        &DrawingArea<BitMapBackend, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'static> as DrawingBackend>::ErrorType>>,
    G: FnOnce(
        &DrawingArea<SVGBackend, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<<SVGBackend<'static> as DrawingBackend>::ErrorType>>,
{
    ensure_font();
    if let Some(path) = png {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        draw_png(&root).map_err(|e| PlotError::draw(path, e))?;
        root.present().map_err(|e| PlotError::draw(path, e))?;
    }
    if let Some(path) = svg {
        let root = SVGBackend::new(path, size).into_drawing_area();
        draw_svg(&root).map_err(|e| PlotError::draw(path, e))?;
        root.present().map_err(|e| PlotError::draw(path, e))?;
    }
    Ok(())
}

/// Writes the embedding picture: two panels side by side (1400x650 px), the
/// left coloured by timestep (viridis, with a colour bar), the right by branch
/// (with a legend "branch 0 (n runs)", grey for no branch); thin lines join
/// consecutive steps of each run. Either output may be `None`. Non-finite
/// points are left out (and break the line).
pub fn write_embedding(plot: &EmbeddingPlot, png: Option<&Path>, svg: Option<&Path>) -> Result<(), PlotError> {
    let p = prepare(plot)?;
    write_both(png, svg, EMBEDDING_SIZE, |r| draw_embedding(r, plot, &p), |r| draw_embedding(r, plot, &p))
}

/// One named polyline of [`write_lines`].
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// `[x, y]` in drawing order.
    pub points: Vec<[f64; 2]>,
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    x: (f64, f64),
    y: (f64, f64),
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 24))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_label_formatter(&|v| tick_label(*v, x))
        .y_label_formatter(&|v| tick_label(*v, y))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(225, 225, 225))
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let c = rgb(category_colour(i));
        for piece in finite_pieces(&s.points) {
            chart.draw_series(LineSeries::new(piece.iter().map(|q| (q[0], q[1])), c.stroke_width(2)))?;
        }
        chart
            .draw_series(s.points.iter().filter(|q| finite(q)).map(|q| Circle::new((q[0], q[1]), 2, c.filled())))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x - 8, y), (x + 8, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    Ok(())
}

/// Writes a simple line chart (1000x600 px), one coloured polyline with a
/// legend entry per series, e.g. a per-patch trajectory against the shape's.
/// Either output may be `None`; non-finite points are left out.
pub fn write_lines(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    png: Option<&Path>,
    svg: Option<&Path>,
) -> Result<(), PlotError> {
    if series.is_empty() {
        return Err(PlotError::Empty("no series".into()));
    }
    let all = || series.iter().flat_map(|s| s.points.iter()).filter(|p| finite(p));
    let x = padded_range(all().map(|p| p[0]))?;
    let y = padded_range(all().map(|p| p[1]))?;
    write_both(
        png,
        svg,
        LINES_SIZE,
        |r| draw_lines(r, title, x_label, y_label, series, x, y),
        |r| draw_lines(r, title, x_label, y_label, series, x, y),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn luminance((r, g, b): (u8, u8, u8)) -> f64 {
        0.2126 * r as f64 + 0.7152 * g as f64 + 0.0722 * b as f64
    }

    pub(crate) fn is_png(path: &Path) -> bool {
        std::fs::read(path).map(|b| b.starts_with(b"\x89PNG\r\n\x1a\n") && b.len() > 1000).unwrap_or(false)
    }

    fn is_svg(path: &Path) -> bool {
        std::fs::read_to_string(path)
            .map(|s| {
                let s = s.trim_start();
                s.starts_with("<svg") || s.starts_with("<?xml")
            })
            .unwrap_or(false)
    }

    #[test]
    fn viridis_endpoints_and_monotone_luminance() {
        assert_eq!(viridis(0.0), (68, 1, 84));
        assert_eq!(viridis(1.0), (253, 231, 37));
        assert_eq!(viridis(-3.0), viridis(0.0));
        assert_eq!(viridis(7.0), viridis(1.0));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        let mut last = -1.0;
        for i in 0..=200 {
            let l = luminance(viridis(i as f64 / 200.0));
            assert!(l > last, "luminance falls at {i}: {l} after {last}");
            last = l;
        }
    }

    #[test]
    fn tick_labels() {
        assert_eq!(tick_label(-1e-17, (-1.1, 1.1)), "0.0");
        assert_eq!(tick_label(0.4, (-1.1, 1.1)), "0.4");
        assert_eq!(tick_label(15.0, (-1.0, 31.0)), "15");
        assert_eq!(tick_label(0.005, (0.0, 0.05)), "0.005");
        assert_eq!(tick_label(2e6, (0.0, 3e6)), "2.00e6");
    }

    #[test]
    fn degenerate_ranges_are_widened() {
        let (lo, hi) = padded_range([2.0, 2.0].into_iter()).unwrap();
        assert!(lo < 2.0 && hi > 2.0);
        let (lo, hi) = padded_range([0.0].into_iter()).unwrap();
        assert!(lo < 0.0 && hi > 0.0);
        let (lo, hi) = padded_range([1.0, f64::NAN, 3.0].into_iter()).unwrap();
        assert!(lo < 1.0 && hi > 3.0 && hi < 3.2);
        assert!(matches!(padded_range([f64::NAN].into_iter()), Err(PlotError::Empty(_))));
        assert!(matches!(padded_range([-1e308, 1e308].into_iter()), Err(PlotError::BadRange(_))));
    }

    fn run(name: &str, branch: Option<usize>, f: impl Fn(f64) -> [f64; 2]) -> Trajectory {
        let steps: Vec<usize> = (0..20).collect();
        let points = steps.iter().map(|&s| f(s as f64 / 19.0)).collect();
        Trajectory { run: name.into(), branch, steps, points }
    }

    fn synthetic() -> Vec<Trajectory> {
        let mut runs = Vec::new();
        for k in 0..4 {
            let a = 0.1 * k as f64;
            runs.push(run(&format!("up{k}"), Some(0), move |t| [t * 3.0 + a, t * t * 2.0 + a]));
            runs.push(run(&format!("down{k}"), Some(1), move |t| [t * 3.0 + a, -t * t * 2.0 - a]));
        }
        runs.push(run("odd", None, |t| [t, 0.5 * (t * 6.0).sin()]));
        runs
    }

    #[test]
    fn embedding_writes_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        let runs = synthetic();
        let plot = EmbeddingPlot {
            title: "test embedding",
            x_label: "PC 1",
            y_label: "PC 2",
            trajectories: &runs,
            highlight: Some("down2"),
        };
        let (png, svg) = (dir.path().join("e.png"), dir.path().join("e.svg"));
        write_embedding(&plot, Some(&png), Some(&svg)).unwrap();
        assert!(is_png(&png));
        assert!(is_svg(&svg));
        if let Ok(d) = std::env::var("COSMA_PLOT_DIR") {
            let d = Path::new(&d);
            write_embedding(&plot, Some(&d.join("embedding.png")), Some(&d.join("embedding.svg"))).unwrap();
        }
    }

    #[test]
    fn embedding_single_periodic_run_and_degenerate_points() {
        let dir = tempfile::tempdir().unwrap();
        let steps: Vec<usize> = (0..48).collect();
        let points = steps
            .iter()
            .map(|&s| {
                let a = s as f64 / 48.0 * std::f64::consts::TAU;
                [a.cos(), 0.6 * (2.0 * a).sin()]
            })
            .collect();
        let gallop = [Trajectory { run: "gallop".into(), branch: Some(0), steps, points }];
        let plot =
            EmbeddingPlot { title: "GALLOP", x_label: "x", y_label: "y", trajectories: &gallop, highlight: None };
        let png = dir.path().join("g.png");
        write_embedding(&plot, Some(&png), None).unwrap();
        assert!(is_png(&png));
        if let Ok(d) = std::env::var("COSMA_PLOT_DIR") {
            write_embedding(&plot, Some(&Path::new(&d).join("gallop.png")), None).unwrap();
        }

        // All points equal, a single step, a NaN: drawn, not a panic.
        let same = [Trajectory {
            run: "same".into(),
            branch: None,
            steps: vec![3, 3, 3],
            points: vec![[1.0, 1.0], [f64::NAN, 0.0], [1.0, 1.0]],
        }];
        let plot =
            EmbeddingPlot { title: "same", x_label: "x", y_label: "y", trajectories: &same, highlight: Some("same") };
        let svg = dir.path().join("s.svg");
        write_embedding(&plot, Some(&png), Some(&svg)).unwrap();
        assert!(is_png(&png) && is_svg(&svg));
        if let Ok(d) = std::env::var("COSMA_PLOT_DIR") {
            write_embedding(&plot, Some(&Path::new(&d).join("same.png")), None).unwrap();
        }
    }

    #[test]
    fn embedding_rejects_bad_input() {
        let plot = EmbeddingPlot { title: "t", x_label: "x", y_label: "y", trajectories: &[], highlight: None };
        assert!(matches!(write_embedding(&plot, None, None), Err(PlotError::Empty(_))));
        let bad = [Trajectory { run: "r".into(), branch: None, steps: vec![0, 1], points: vec![[0.0, 0.0]] }];
        let plot = EmbeddingPlot { trajectories: &bad, ..plot };
        let e = write_embedding(&plot, None, None).unwrap_err();
        assert!(matches!(e, PlotError::LengthMismatch { left_len: 2, right_len: 1, .. }), "{e}");
        let nan = [Trajectory { run: "r".into(), branch: None, steps: vec![0], points: vec![[f64::NAN, 0.0]] }];
        let plot = EmbeddingPlot { trajectories: &nan, ..plot };
        assert!(matches!(write_embedding(&plot, None, None), Err(PlotError::Empty(_))));
    }

    #[test]
    fn unwritable_path_is_a_draw_error() {
        let runs = synthetic();
        let plot = EmbeddingPlot { title: "t", x_label: "x", y_label: "y", trajectories: &runs, highlight: None };
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("missing-dir").join("e.png");
        let e = write_embedding(&plot, Some(&png), None).unwrap_err();
        assert!(matches!(&e, PlotError::Draw { path, .. } if path == &png), "{e}");
    }

    #[test]
    fn lines_write_png_and_svg() {
        let dir = tempfile::tempdir().unwrap();
        let series = vec![
            Series { name: "shape".into(), points: (0..30).map(|i| [i as f64, (i as f64 * 0.3).sin()]).collect() },
            Series { name: "patch 3".into(), points: (0..30).map(|i| [i as f64, (i as f64 * 0.3).cos()]).collect() },
        ];
        let (png, svg) = (dir.path().join("l.png"), dir.path().join("l.svg"));
        write_lines("trajectories", "step", "value", &series, Some(&png), Some(&svg)).unwrap();
        assert!(is_png(&png) && is_svg(&svg));
        if let Ok(d) = std::env::var("COSMA_PLOT_DIR") {
            write_lines("trajectories", "step", "value", &series, Some(&Path::new(&d).join("lines.png")), None)
                .unwrap();
        }
        assert!(matches!(write_lines("t", "x", "y", &[], Some(&png), None), Err(PlotError::Empty(_))));
        let flat = [Series { name: "flat".into(), points: vec![[1.0, 1.0]] }];
        write_lines("t", "x", "y", &flat, Some(&png), None).unwrap();
    }
}
