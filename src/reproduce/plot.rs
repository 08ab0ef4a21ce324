//! The three PNG figures of `mimic reproduce` (the paper's Section V): the learner's input error
//! (Figure 2), the tracking error (Figure 3), and the time series of the learner-driven run.
//!
//! Every figure is 1280×720 RGB, drawn with plotters into a memory buffer, encoded as PNG and
//! written atomically (a temporary file in the target's directory, then a rename), so a crash or
//! an error never leaves half a PNG under the final name. Text uses DejaVu Sans embedded in the
//! binary (`assets/fonts/DejaVuSans.ttf`, licence in `assets/fonts/LICENSE-DejaVu`) through
//! plotters' pure-Rust `ab_glyph` path: no system font, fontconfig or freetype is needed.
//!
//! # Data the figures accept
//!
//! All values are SI (seconds, volts, radians). Nothing here panics on bad numbers:
//! - a point whose time or value is NaN or ±inf is skipped, and the line breaks there;
//! - on a log axis a value ≤ 0 is skipped (it has no place on the axis); a positive value below
//!   the axis floor [`LOG_FLOOR`] = 1e-12 is clamped to the floor, so it shows at the bottom edge;
//! - a non-finite `t_cut` is ignored (no mark).
//!
//! What is an error ([`PlotError`]): no curve at all, a curve with no points, `t` and `v` of
//! different lengths, nothing drawable in any curve, and failures to draw or write the file.
//!
//! # Many points
//!
//! A curve longer than 2·[`MAX_BUCKETS`] points is decimated before drawing: its points are cut
//! into at most [`MAX_BUCKETS`] consecutive chunks and each chunk keeps its minimum and its
//! maximum (in time order). That is at least one chunk per pixel column of the plot, so the
//! min/max envelope, spikes included, looks the same as the full curve.

use std::io;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::{DashedPathElement, EmptyElement};
use plotters::prelude::*;

/// Width of every figure (pixels).
const WIDTH: u32 = 1280;
/// Height of every figure (pixels).
const HEIGHT: u32 = 720;

/// The lowest value a log axis shows; positive values below it are clamped onto it.
pub const LOG_FLOOR: f64 = 1e-12;

/// At most this many chunks per curve after decimation (each keeps ≤ 2 points); more than the
/// ~1100 pixel columns of a plot, so the drawn envelope is unchanged.
pub const MAX_BUCKETS: usize = 2048;

/// Figure 3 switches to a log y axis when max/min of its positive values exceeds this (3 decades).
const LOG_SPAN: f64 = 1e3;

/// Curve colours of Figure 2 by position in `curves` (the paper's order): regression magenta,
/// inverse blue, regression with t_cut black, inverse with t_cut red, online orange; then teal,
/// brown, grey, cycling.
const INPUT_ERROR_COLOURS: [RGBColor; 8] = [
    RGBColor(200, 0, 200),
    RGBColor(0, 70, 230),
    RGBColor(0, 0, 0),
    RGBColor(220, 0, 0),
    RGBColor(240, 140, 0),
    RGBColor(0, 150, 150),
    RGBColor(140, 80, 20),
    RGBColor(120, 120, 120),
];

/// Curve colours of Figure 3 by position: MPC green, inverse after t_cut red; then blue, magenta,
/// black, orange, teal, brown, cycling.
const TRACKING_COLOURS: [RGBColor; 8] = [
    RGBColor(0, 150, 0),
    RGBColor(220, 0, 0),
    RGBColor(0, 70, 230),
    RGBColor(200, 0, 200),
    RGBColor(0, 0, 0),
    RGBColor(240, 140, 0),
    RGBColor(0, 150, 150),
    RGBColor(140, 80, 20),
];

/// Colour of the dashed t_cut mark.
const T_CUT_COLOUR: RGBColor = RGBColor(90, 90, 90);
/// Colour of the dotted guide lines of Figure 2.
const GUIDE_COLOUR: RGBColor = RGBColor(150, 150, 150);

/// One curve: name for the legend, times (s), values.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// Sample times (s), same length as `v`.
    pub t: Vec<f64>,
    /// Sample values (SI units of the figure's y axis).
    pub v: Vec<f64>,
}

/// Why a figure was not written. Every message names what was wrong, and the file when there is one.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to draw: `what` names the empty input (e.g. "curves", "curve 'inverse'").
    #[error("{path}: nothing to plot: {what} is empty")]
    Empty {
        /// The figure that was asked for.
        path: PathBuf,
        /// What had no (drawable) data.
        what: String,
    },
    /// Two sequences that must pair up point by point differ in length.
    #[error("{path}: {what} has {got} values but its time axis has {expected}")]
    LengthMismatch {
        /// The figure that was asked for.
        path: PathBuf,
        /// The sequence whose length is wrong.
        what: String,
        /// Length of the time axis.
        expected: usize,
        /// Length of `what`.
        got: usize,
    },
    /// plotters failed while drawing (e.g. the embedded font could not be loaded).
    #[error("cannot draw {path}: {message}")]
    Draw {
        /// The figure that was asked for.
        path: PathBuf,
        /// plotters' description of the failure.
        message: String,
    },
    /// The file could not be written (missing directory, permissions, full disk...).
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file being written (the temporary file or the final name).
        path: PathBuf,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

/// Figure 2 of the paper: ‖u_learner(ŝ_t) − û_t^et‖₂ over time, log y axis (volts), x = time (s),
/// one coloured line per curve with a legend, a dashed vertical line at t_cut when given, and
/// dotted horizontal guide lines at 1e-3, 1e-4, 1e-5 V. Title "Input error of the learner vs the expert MPC".
///
/// Colours by position in `curves`: regression magenta, inverse blue, regression with t_cut
/// black, inverse with t_cut red, online orange, then teal, brown, grey (cycling). The y range
/// spans the decades of the finite positive values, floored at [`LOG_FLOOR`]; values ≤ 0 or
/// non-finite are skipped, and positive values below the floor are drawn on it. A guide line
/// outside that range is not drawn.
///
/// # Errors
/// [`PlotError::Empty`] when `curves` is empty, a curve has no points, or no curve has a finite
/// positive value; [`PlotError::LengthMismatch`] when a curve's `t` and `v` differ in length;
/// [`PlotError::Draw`] / [`PlotError::Io`] when drawing or writing `path` fails.
pub fn input_error_figure(path: &Path, curves: &[Series], t_cut: Option<f64>) -> Result<(), PlotError> {
    check_curves(path, curves)?;
    let y = log_axis(path, curves)?;
    let panel = Panel {
        x: time_range(curves.iter().map(|c| c.t.as_slice()), t_cut),
        y,
        x_desc: "time t (s)",
        y_desc: "‖u_ln − u_et‖₂ (V)",
        lines: lines_of(curves, &INPUT_ERROR_COLOURS, y),
        guides: vec![1e-3, 1e-4, 1e-5],
        t_cut,
        first_wide: false,
    };
    render(path, "Input error of the learner vs the expert MPC", &[panel])
}

/// Figure 3: 2-norm tracking error ‖y − r‖ over time (rad) for the MPC-driven run and the learner
/// after t_cut; linear y axis unless the data span > 3 decades (then log); t_cut marked.
///
/// Colours by position in `curves`: MPC green, inverse after t_cut red, then blue, magenta,
/// black, orange, teal, brown (cycling). The span is max/min over the finite positive values;
/// on a log axis the rules of [`input_error_figure`] apply, on a linear one only non-finite values
/// are skipped and the axis starts at 0 unless a value is negative.
///
/// # Errors
/// As [`input_error_figure`]; `Empty` when no curve has a finite value (a finite positive one on
/// a log axis).
pub fn tracking_error_figure(path: &Path, curves: &[Series], t_cut: Option<f64>) -> Result<(), PlotError> {
    check_curves(path, curves)?;
    let y = tracking_axis(path, curves)?;
    let panel = Panel {
        x: time_range(curves.iter().map(|c| c.t.as_slice()), t_cut),
        y,
        x_desc: "time t (s)",
        y_desc: "tracking error ‖y − r‖₂ (rad)",
        lines: lines_of(curves, &TRACKING_COLOURS, y),
        guides: Vec::new(),
        t_cut,
        // The learner lies on the MPC's curve: draw the MPC's (the first) wide under it.
        first_wide: true,
    };
    render(path, "Tracking error of the expert MPC and the learner", &[panel])
}

/// Time series of the learner-driven run: upper panel reference and output (rad), lower panel input (V),
/// shared time axis, t_cut marked when given.
///
/// Reference black, output blue, input red; linear axes; non-finite points are skipped.
///
/// # Errors
/// [`PlotError::Empty`] when `t` is empty or a panel has no finite value;
/// [`PlotError::LengthMismatch`] when `reference`, `output` or `input` differs in length from `t`;
/// [`PlotError::Draw`] / [`PlotError::Io`] when drawing or writing `path` fails.
pub fn time_series_figure(
    path: &Path,
    t: &[f64],
    reference: &[f64],
    output: &[f64],
    input: &[f64],
    t_cut: Option<f64>,
) -> Result<(), PlotError> {
    if t.is_empty() {
        return Err(PlotError::Empty { path: path.to_owned(), what: "t".into() });
    }
    for (what, v) in [("reference", reference), ("output", output), ("input", input)] {
        if v.len() != t.len() {
            return Err(PlotError::LengthMismatch {
                path: path.to_owned(),
                what: what.into(),
                expected: t.len(),
                got: v.len(),
            });
        }
    }
    let x = time_range([t], t_cut);
    let upper_y = linear_axis(path, [reference, output], "reference and output", false)?;
    let lower_y = linear_axis(path, [input], "input", false)?;
    let line = |name: &str, v: &[f64], colour: RGBColor| Line {
        name: name.to_owned(),
        colour,
        segments: segments(t, v, |v| v.is_finite().then_some(v)),
    };
    let upper = Panel {
        x,
        y: upper_y,
        x_desc: "",
        y_desc: "angle (rad)",
        lines: vec![line("reference r", reference, RGBColor(0, 0, 0)), line("output y", output, RGBColor(0, 70, 230))],
        guides: Vec::new(),
        t_cut,
        first_wide: false,
    };
    let lower = Panel {
        x,
        y: lower_y,
        x_desc: "time t (s)",
        y_desc: "input u (V)",
        lines: vec![line("input u", input, RGBColor(220, 0, 0))],
        guides: Vec::new(),
        t_cut,
        first_wide: false,
    };
    render(path, "Learner-driven run: reference, output and input", &[upper, lower])
}

/// A process plant's run in three panels: the outputs with their setpoints (black) and bounds
/// (dotted), the inputs with theirs, and the learner's input error (log axis; without it, two
/// panels) — the figure of `mimic reproduce --scenarios fractionator`.
///
/// # Errors
/// As [`time_series_figure`]: an empty time axis or panel, or curves of another length than `t`.
#[allow(clippy::too_many_arguments)]
pub fn process_figure(
    path: &Path,
    title: &str,
    t: &[f64],
    outputs: &[Series],
    setpoints: &[Series],
    output_bounds: &[f64],
    inputs: &[Series],
    input_bounds: &[f64],
    input_error: Option<&Series>,
    t_cut: Option<f64>,
) -> Result<(), PlotError> {
    if t.is_empty() {
        return Err(PlotError::Empty { path: path.to_owned(), what: "t".into() });
    }
    for c in outputs.iter().chain(setpoints).chain(inputs) {
        if c.v.len() != t.len() || c.t.len() != t.len() {
            return Err(PlotError::LengthMismatch {
                path: path.to_owned(),
                what: format!("curve '{}'", c.name),
                expected: t.len(),
                got: c.v.len(),
            });
        }
    }
    if let Some(e) = input_error {
        check_curves(path, std::slice::from_ref(e))?;
    }
    let x = time_range([t], t_cut);
    let values = |curves: &[Series], bounds: &[f64]| -> Vec<Vec<f64>> {
        curves.iter().map(|c| c.v.clone()).chain(std::iter::once(bounds.to_vec())).collect()
    };
    let upper_values = values(&[outputs, setpoints].concat(), output_bounds);
    let lower_values = values(inputs, input_bounds);
    let upper_y = linear_axis(path, upper_values.iter().map(Vec::as_slice), "outputs", false)?;
    let lower_y = linear_axis(path, lower_values.iter().map(Vec::as_slice), "inputs", false)?;
    let mut upper_lines = lines_of(outputs, &TRACKING_COLOURS, upper_y);
    for c in setpoints {
        upper_lines.push(Line {
            name: c.name.clone(),
            colour: RGBColor(0, 0, 0),
            segments: segments(&c.t, &c.v, |v| v.is_finite().then_some(v)),
        });
    }
    let mut panels = vec![
        Panel {
            x,
            y: upper_y,
            x_desc: "",
            y_desc: "outputs y",
            lines: upper_lines,
            guides: output_bounds.to_vec(),
            t_cut,
            first_wide: false,
        },
        Panel {
            x,
            y: lower_y,
            x_desc: "",
            y_desc: "inputs u",
            lines: lines_of(inputs, &INPUT_ERROR_COLOURS[1..], lower_y),
            guides: input_bounds.to_vec(),
            t_cut,
            first_wide: false,
        },
    ];
    match input_error {
        Some(e) => {
            let error_y = log_axis(path, std::slice::from_ref(e))?;
            panels.push(Panel {
                x,
                y: error_y,
                x_desc: "time t (s)",
                y_desc: "|u_learner − u_expert|",
                lines: lines_of(std::slice::from_ref(e), &INPUT_ERROR_COLOURS[3..], error_y),
                guides: Vec::new(),
                t_cut,
                first_wide: false,
            });
        }
        None => panels[1].x_desc = "time t (s)",
    }
    render(path, title, &panels)
}

/// A y axis and its range.
#[derive(Debug, Clone, Copy, PartialEq)]
enum YAxis {
    Linear {
        lo: f64,
        hi: f64,
    },
    /// Decade-aligned, `lo` ≥ [`LOG_FLOOR`].
    Log {
        lo: f64,
        hi: f64,
    },
}

/// One curve ready to draw: its runs of drawable points (already decimated).
struct Line {
    name: String,
    colour: RGBColor,
    segments: Vec<Vec<(f64, f64)>>,
}

/// One chart of a figure.
struct Panel {
    x: (f64, f64),
    y: YAxis,
    x_desc: &'static str,
    y_desc: &'static str,
    lines: Vec<Line>,
    /// Dotted horizontal lines (drawn only inside the y range).
    guides: Vec<f64>,
    t_cut: Option<f64>,
    /// Draw the first curve wide, so later ones that coincide with it leave it visible.
    first_wide: bool,
}

fn check_curves(path: &Path, curves: &[Series]) -> Result<(), PlotError> {
    if curves.is_empty() {
        return Err(PlotError::Empty { path: path.to_owned(), what: "curves".into() });
    }
    for c in curves {
        if c.t.is_empty() {
            return Err(PlotError::Empty { path: path.to_owned(), what: format!("curve '{}'", c.name) });
        }
        if c.v.len() != c.t.len() {
            return Err(PlotError::LengthMismatch {
                path: path.to_owned(),
                what: format!("curve '{}'", c.name),
                expected: c.t.len(),
                got: c.v.len(),
            });
        }
    }
    Ok(())
}

/// Min and max of the finite positive values; (0, 0) when there is none.
fn positive_extent<'a>(values: impl IntoIterator<Item = &'a [f64]>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0_f64);
    for &v in values.into_iter().flatten() {
        if v.is_finite() && v > 0.0 {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if hi > 0.0 {
        (lo, hi)
    } else {
        (0.0, 0.0)
    }
}

/// Figure 3's y axis: log when the finite positive values span more than [`LOG_SPAN`], else linear from 0.
fn tracking_axis(path: &Path, curves: &[Series]) -> Result<YAxis, PlotError> {
    let (lo, hi) = positive_extent(curves.iter().map(|c| c.v.as_slice()));
    if lo > 0.0 && hi / lo > LOG_SPAN {
        log_axis(path, curves)
    } else {
        linear_axis(path, curves.iter().map(|c| c.v.as_slice()), "curves", true)
    }
}

/// Decade-aligned log range of the curves' finite positive values, floored at [`LOG_FLOOR`].
fn log_axis(path: &Path, curves: &[Series]) -> Result<YAxis, PlotError> {
    let (lo, hi) = positive_extent(curves.iter().map(|c| c.v.as_slice()));
    if hi <= 0.0 {
        return Err(PlotError::Empty {
            path: path.to_owned(),
            what: "the finite positive values of the curves (log axis)".into(),
        });
    }
    let lo = 10f64.powf(lo.max(LOG_FLOOR).log10().floor());
    let mut hi = 10f64.powf(hi.max(LOG_FLOOR).log10().ceil());
    if hi <= lo * 1.5 {
        hi = lo * 10.0;
    }
    Ok(YAxis::Log { lo, hi })
}

/// Linear range of the finite values with a 5 % margin; starts at 0 when `from_zero` and no value
/// is negative. A constant series gets a ±(10 % or 1) window.
fn linear_axis<'a>(
    path: &Path,
    values: impl IntoIterator<Item = &'a [f64]>,
    what: &str,
    from_zero: bool,
) -> Result<YAxis, PlotError> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &v in values.into_iter().flatten() {
        if v.is_finite() {
            lo = lo.min(v);
            hi = hi.max(v);
        }
    }
    if lo > hi {
        return Err(PlotError::Empty { path: path.to_owned(), what: format!("the finite values of the {what}") });
    }
    if from_zero && lo >= 0.0 {
        lo = 0.0;
    }
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(lo.abs()).max(f64::MIN_POSITIVE) {
        let pad = if hi.abs() > 0.0 { 0.1 * hi.abs() } else { 1.0 };
        return Ok(YAxis::Linear { lo: if from_zero && lo >= 0.0 { 0.0 } else { lo - pad }, hi: hi + pad });
    }
    let lo = if from_zero && lo >= 0.0 { 0.0 } else { lo - 0.05 * span };
    Ok(YAxis::Linear { lo, hi: hi + 0.05 * span })
}

/// Time range of the finite times (and of a finite t_cut, so its mark is always visible).
fn time_range<'a>(times: impl IntoIterator<Item = &'a [f64]>, t_cut: Option<f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for t in times.into_iter().flatten().copied().chain(t_cut) {
        if t.is_finite() {
            lo = lo.min(t);
            hi = hi.max(t);
        }
    }
    if lo > hi {
        (0.0, 1.0)
    } else if hi - lo <= f64::EPSILON * hi.abs().max(1.0) {
        (lo - 0.5, hi + 0.5)
    } else {
        (lo, hi)
    }
}

fn lines_of(curves: &[Series], colours: &[RGBColor], y: YAxis) -> Vec<Line> {
    curves
        .iter()
        .enumerate()
        .map(|(i, c)| {
            // On a log axis a positive value below the axis is drawn on its bottom edge: plotters
            // does not clip a line to the plot area, so it would run over the axis labels.
            let keep = |v: f64| match y {
                YAxis::Linear { .. } => v.is_finite().then_some(v),
                YAxis::Log { lo, .. } => (v.is_finite() && v > 0.0).then_some(v.max(lo.max(LOG_FLOOR))),
            };
            Line { name: c.name.clone(), colour: colours[i % colours.len()], segments: segments(&c.t, &c.v, keep) }
        })
        .collect()
}

/// The runs of drawable points of (t, v): `keep` maps a value to its drawn value or None (skip,
/// and break the line); a non-finite time is skipped too. Decimated to ≤ 2·[`MAX_BUCKETS`] points
/// (min and max of each chunk of consecutive samples, in time order) when longer.
fn segments(t: &[f64], v: &[f64], keep: impl Fn(f64) -> Option<f64>) -> Vec<Vec<(f64, f64)>> {
    let n = t.len().min(v.len());
    let chunk = n.div_ceil(MAX_BUCKETS).max(1);
    let mut out = Vec::new();
    let mut run: Vec<(f64, f64)> = Vec::new();
    let mut flush = |run: &mut Vec<(f64, f64)>| {
        if !run.is_empty() {
            out.push(decimate(run, chunk));
            run.clear();
        }
    };
    for i in 0..n {
        match keep(v[i]) {
            Some(y) if t[i].is_finite() => run.push((t[i], y)),
            _ => flush(&mut run),
        }
    }
    flush(&mut run);
    out
}

/// Min/max decimation: each chunk of `chunk` consecutive points keeps its lowest and its highest
/// point, in their original order (so spikes survive). `chunk` ≤ 2 leaves the run as it is.
fn decimate(run: &[(f64, f64)], chunk: usize) -> Vec<(f64, f64)> {
    if chunk <= 2 {
        return run.to_vec();
    }
    let mut out = Vec::with_capacity(2 * run.len().div_ceil(chunk));
    for c in run.chunks(chunk) {
        let (mut imin, mut imax) = (0, 0);
        for (i, p) in c.iter().enumerate() {
            if p.1 < c[imin].1 {
                imin = i;
            }
            if p.1 > c[imax].1 {
                imax = i;
            }
        }
        let (a, b) = (imin.min(imax), imin.max(imax));
        out.push(c[a]);
        if b != a {
            out.push(c[b]);
        }
    }
    out
}

/// The embedded font, registered once per process under every family name plotters asks for.
fn ensure_font(path: &Path) -> Result<(), PlotError> {
    static FONT: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/assets/fonts/DejaVuSans.ttf"));
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        ["sans-serif", "serif", "monospace"]
            .iter()
            .all(|family| plotters::style::register_font(family, FontStyle::Normal, FONT).is_ok())
    });
    if ok {
        Ok(())
    } else {
        Err(PlotError::Draw {
            path: path.to_owned(),
            message: "the embedded font assets/fonts/DejaVuSans.ttf is not a valid TrueType font".into(),
        })
    }
}

/// Draws the panels (stacked, sharing the figure) under a title and writes the PNG atomically.
fn render(path: &Path, title: &str, panels: &[Panel]) -> Result<(), PlotError> {
    ensure_font(path)?;
    let mut rgb = vec![0u8; WIDTH as usize * HEIGHT as usize * 3];
    draw_figure(&mut rgb, title, panels).map_err(|message| PlotError::Draw { path: path.to_owned(), message })?;
    write_png_atomically(path, &rgb)
}

fn draw_figure(rgb: &mut [u8], title: &str, panels: &[Panel]) -> Result<(), String> {
    let root = BitMapBackend::with_buffer(rgb, (WIDTH, HEIGHT)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let body = root.titled(title, ("sans-serif", 30)).map_err(|e| e.to_string())?;
    let mut rest = body;
    for (i, panel) in panels.iter().enumerate() {
        // Equal heights; the last panel takes what is left (it also carries the x axis title).
        let area = if i + 1 < panels.len() {
            let (_, h) = rest.dim_in_pixel();
            let share = h / (panels.len() - i) as u32;
            let (top, bottom) = rest.split_vertically(share.saturating_sub(20));
            rest = bottom;
            top
        } else {
            rest.clone()
        };
        match panel.y {
            YAxis::Linear { lo, hi } => draw_panel(&area, panel, RangedCoordf64::from(lo..hi), false),
            // Nudged outwards so rounding in plotters' key points keeps the end decades labelled.
            YAxis::Log { lo, hi } => draw_panel(
                &area,
                panel,
                LogCoord::<f64>::from((lo * (1.0 - 1e-9)..hi * (1.0 + 1e-9)).log_scale()),
                true,
            ),
        }
        .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

fn draw_panel<DB, Y>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    y: Y,
    log: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>
where
    DB: DrawingBackend,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let (x0, x1) = panel.x;
    let mut chart = ChartBuilder::on(area)
        .margin_top(10)
        .margin_right(30)
        .margin_left(10)
        .x_label_area_size(if panel.x_desc.is_empty() { 35 } else { 60 })
        .y_label_area_size(95)
        .build_cartesian_2d(x0..x1, y)?;
    let x_step = (x1 - x0) / 10.0;
    let (ylo, yhi) = {
        let r = chart.y_range();
        (r.start, r.end)
    };
    let y_step = (yhi - ylo) / 8.0;
    let x_fmt = move |x: &f64| linear_label(*x, x_step);
    let y_fmt = move |y: &f64| if log { log_label(*y) } else { linear_label(*y, y_step) };
    chart
        .configure_mesh()
        .x_desc(panel.x_desc)
        .y_desc(panel.y_desc)
        .x_labels(11)
        .y_labels(if log { 30 } else { 9 })
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 22))
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .draw()?;

    for &g in &panel.guides {
        if g >= ylo && g <= yhi {
            chart.draw_series(DashedLineSeries::new([(x0, g), (x1, g)], 2, 5, GUIDE_COLOUR.stroke_width(2)))?;
        }
    }
    let count = panel.lines.len();
    for (i, line) in panel.lines.iter().enumerate() {
        let style = line.colour.stroke_width(if panel.first_wide && count > 1 && i == 0 { 5 } else { 2 });
        let mut labelled = false;
        for seg in &line.segments {
            // Two-point paths, not one polyline: plotters joins the segments of a wide polyline
            // with mitres, which at the near-reversals of a min/max envelope shoot spikes across
            // the whole figure.
            let series = if seg.len() == 1 {
                chart.draw_series(LineSeries::new(seg.iter().copied(), style))?
            } else {
                chart.draw_series(seg.windows(2).map(|w| PathElement::new(vec![w[0], w[1]], style)))?
            };
            if !labelled {
                let colour = line.colour;
                series
                    .label(line.name.as_str())
                    .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(3)));
                labelled = true;
            }
        }
        if !labelled {
            // Keep the legend entry so a curve with nothing drawable is visibly reported as such.
            let colour = line.colour;
            chart
                .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
                .label(format!("{} (no data)", line.name))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 24, y)], colour.stroke_width(3)));
        }
    }
    if let Some(tc) = panel.t_cut.filter(|t| t.is_finite()) {
        let style = T_CUT_COLOUR.stroke_width(2);
        chart.draw_series(DashedLineSeries::new([(tc, ylo), (tc, yhi)], 10, 6, style))?.label(t_cut_label(tc)).legend(
            move |(x, y)| {
                EmptyElement::at((x, y)) + DashedPathElement::new([(0, 0), (24, 0)], 7, 5, T_CUT_COLOUR.stroke_width(3))
            },
        );
    }
    let position = legend_corner(area, &chart.plotting_area().dim_in_pixel(), panel, log);
    chart
        .configure_series_labels()
        .position(position)
        .margin(12)
        .legend_area_size(32)
        .label_font(("sans-serif", 18))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(120, 120, 120))
        .draw()
}

fn t_cut_label(t_cut: f64) -> String {
    format!("t_cut = {} s", trim_zeros(format!("{t_cut:.3}")))
}

/// The corner of the plot where the legend hides the fewest data points (ties: upper right,
/// upper left, lower right, lower left), from the legend's estimated size in pixels.
fn legend_corner<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    plot: &(u32, u32),
    panel: &Panel,
    log: bool,
) -> SeriesLabelPosition {
    let font: TextStyle = ("sans-serif", 18).into();
    let mut labels: Vec<String> = panel.lines.iter().map(|l| l.name.clone() + " (no data)").collect();
    if let Some(tc) = panel.t_cut.filter(|t| t.is_finite()) {
        labels.push(t_cut_label(tc));
    }
    let text_w = labels.iter().filter_map(|l| area.estimate_text_size(l, &font).ok()).map(|s| s.0).max().unwrap_or(0);
    let (w, h) = (text_w as f64 + 80.0, labels.len() as f64 * 24.0 + 30.0);
    let (fx, fy) = ((w / plot.0.max(1) as f64).min(1.0), (h / plot.1.max(1) as f64).min(1.0));
    let (x0, x1) = panel.x;
    let (ylo, yhi) = match panel.y {
        YAxis::Linear { lo, hi } => (lo, hi),
        YAxis::Log { lo, hi } => (lo.log10(), hi.log10()),
    };
    let mut counts = [0usize; 4]; // upper right, upper left, lower right, lower left
    for (px, py) in panel.lines.iter().flat_map(|l| l.segments.iter().flatten()) {
        let u = (px - x0) / (x1 - x0);
        let v = ((if log { py.log10() } else { *py }) - ylo) / (yhi - ylo);
        let (right, left, top, bottom) = (u >= 1.0 - fx, u <= fx, v >= 1.0 - fy, v <= fy);
        counts[0] += (right && top) as usize;
        counts[1] += (left && top) as usize;
        counts[2] += (right && bottom) as usize;
        counts[3] += (left && bottom) as usize;
    }
    let best = (0..4).min_by_key(|&i| counts[i]).unwrap_or(0);
    [
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
    ][best]
        .clone()
}

/// "2.500" → "2.5", "40.000" → "40".
fn trim_zeros(s: String) -> String {
    if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_owned()
    } else {
        s
    }
}

/// Label of a log-axis key point: "1e-5" at powers of ten, nothing between (those are minor ticks).
fn log_label(v: f64) -> String {
    let e = v.log10();
    if (e - e.round()).abs() < 1e-6 {
        format!("1e{}", e.round() as i64)
    } else {
        String::new()
    }
}

/// Label of a linear-axis key point with as many decimals as the tick step needs; scientific
/// notation for very large or very small magnitudes.
fn linear_label(v: f64, step: f64) -> String {
    let step = step.abs();
    let mag = v.abs().max(step);
    if v == 0.0 || v.abs() < step * 1e-6 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&mag) {
        return format!("{v:.1e}");
    }
    // One decimal more than the step needs, then trailing zeros dropped: 0.25 steps read "0.25".
    let decimals = if step > 0.0 { (1.0 - step.log10().floor()).clamp(0.0, 7.0) as usize } else { 3 };
    trim_zeros(format!("{v:.decimals$}"))
}

/// Encodes the RGB buffer as PNG and writes it to `path` atomically
/// ([`support::fsutil::write_output`]): on any failure a regular `path` is unchanged.
fn write_png_atomically(path: &Path, rgb: &[u8]) -> Result<(), PlotError> {
    support::fsutil::write_output(path, |w| {
        let mut enc = png::Encoder::new(w, WIDTH, HEIGHT);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let to_io = |e: png::EncodingError| match e {
            png::EncodingError::IoError(e) => e,
            e => io::Error::other(e.to_string()),
        };
        let mut writer = enc.write_header().map_err(to_io)?;
        writer.write_image_data(rgb).map_err(to_io)?;
        writer.finish().map_err(to_io)
    })
    .map_err(|source| PlotError::Io { path: path.to_owned(), source })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    /// Decodes a PNG file: (width, height, RGB bytes).
    fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
        let file = io::BufReader::new(fs::File::open(path).unwrap());
        let mut reader = png::Decoder::new(file).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// Number of pixels of exactly this colour.
    fn count(rgb: &[u8], c: RGBColor) -> usize {
        rgb.chunks_exact(3).filter(|p| p[0] == c.0 && p[1] == c.1 && p[2] == c.2).count()
    }

    fn assert_figure(path: &Path) -> Vec<u8> {
        let (w, h, rgb) = decode(path);
        assert_eq!((w, h), (WIDTH, HEIGHT));
        let white = count(&rgb, WHITE);
        assert!(white < rgb.len() / 3, "{}: the image is blank", path.display());
        assert!(white > rgb.len() / 6, "{}: the background is not white", path.display());
        // Only the final file: no temporary file is left beside it.
        let dir = path.parent().unwrap();
        let names: Vec<_> = fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(names.iter().all(|n| !n.to_string_lossy().ends_with(".tmp")), "left over: {names:?}");
        rgb
    }

    fn decaying(name: &str, n: usize, v0: f64, rate: f64) -> Series {
        let t: Vec<f64> = (0..n).map(|k| k as f64 * 0.01).collect();
        let v = t.iter().map(|t| v0 * (-rate * t).exp() * (1.0 + 0.3 * (7.0 * t).sin())).collect();
        Series { name: name.into(), t, v }
    }

    #[test]
    fn input_error_figure_draws_each_curve_in_its_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fig2.png");
        let curves = vec![
            decaying("regression", 10_000, 1e-1, 0.05),
            decaying("inverse", 10_000, 1e-2, 0.1),
            decaying("regression, t_cut", 10_000, 3e-2, 0.2),
            decaying("inverse, t_cut", 10_000, 5e-3, 0.3),
            decaying("online", 10_000, 2e-3, 0.08),
        ];
        input_error_figure(&path, &curves, Some(40.0)).unwrap();
        let rgb = assert_figure(&path);
        for (i, c) in curves.iter().enumerate() {
            let n = count(&rgb, INPUT_ERROR_COLOURS[i]);
            assert!(n > 200, "curve {} ({:?}) has only {n} pixels of its colour", c.name, INPUT_ERROR_COLOURS[i]);
        }
        assert!(count(&rgb, T_CUT_COLOUR) > 100, "no t_cut mark");
        assert!(count(&rgb, GUIDE_COLOUR) > 100, "no guide lines");
    }

    #[test]
    fn tracking_error_figure_uses_linear_or_log_axis_by_span() {
        let p = Path::new("x.png");
        let narrow = vec![decaying("MPC", 500, 0.5, 0.1)]; // max/min ≈ 10
        assert!(matches!(tracking_axis(p, &narrow).unwrap(), YAxis::Linear { lo, .. } if lo == 0.0));
        let wide = vec![decaying("MPC", 500, 0.5, 3.0)]; // e^-15 ≈ 3e-7 after 5 s
        assert_eq!(tracking_axis(p, &wide).unwrap(), YAxis::Log { lo: 1e-7, hi: 1.0 });

        let dir = tempfile::tempdir().unwrap();
        for (name, curves) in [("lin.png", narrow), ("log.png", wide)] {
            let path = dir.path().join(name);
            let mut curves = curves;
            curves.push(decaying("inverse after t_cut", 500, 0.4, 0.2));
            tracking_error_figure(&path, &curves, Some(2.5)).unwrap();
            let rgb = assert_figure(&path);
            assert!(count(&rgb, TRACKING_COLOURS[0]) > 200, "{name}: no green MPC curve");
            assert!(count(&rgb, TRACKING_COLOURS[1]) > 200, "{name}: no red learner curve");
        }
    }

    #[test]
    fn time_series_figure_draws_two_panels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("series.png");
        let t: Vec<f64> = (0..10_000).map(|k| k as f64 * 1e-3).collect();
        let r: Vec<f64> = t.iter().map(|t| if (t * 0.5) as i64 % 2 == 0 { 0.5 } else { -0.5 }).collect();
        let y: Vec<f64> = t.iter().map(|t| 0.5 * (t * 1.5).sin()).collect();
        let u: Vec<f64> = t.iter().map(|t| (3.0 * (t * 4.0).cos()).clamp(-2.0, 2.0)).collect();
        time_series_figure(&path, &t, &r, &y, &u, Some(5.0)).unwrap();
        let rgb = assert_figure(&path);
        assert!(count(&rgb, RGBColor(0, 70, 230)) > 200, "no output curve");
        assert!(count(&rgb, RGBColor(220, 0, 0)) > 200, "no input curve");
        // Two charts: the t_cut mark appears in both halves of the image.
        let half = rgb.len() / 2;
        assert!(count(&rgb[..half], T_CUT_COLOUR) > 50 && count(&rgb[half..], T_CUT_COLOUR) > 50);
    }

    #[test]
    fn empty_input_is_an_error_naming_what_is_empty() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("e.png");
        let msg = |e: PlotError| e.to_string();

        let e = input_error_figure(&path, &[], None).unwrap_err();
        assert!(matches!(&e, PlotError::Empty { what, .. } if what == "curves"), "{e}");
        assert!(msg(e).contains("e.png"));

        let empty = Series { name: "inverse".into(), t: vec![], v: vec![] };
        let e = tracking_error_figure(&path, &[empty], None).unwrap_err();
        assert!(msg(e).contains("curve 'inverse' is empty"));

        let short = Series { name: "online".into(), t: vec![0.0, 1.0], v: vec![1.0] };
        let e = input_error_figure(&path, &[short], None).unwrap_err();
        assert!(matches!(e, PlotError::LengthMismatch { expected: 2, got: 1, .. }), "{e}");

        let e = time_series_figure(&path, &[], &[], &[], &[], None).unwrap_err();
        assert!(matches!(&e, PlotError::Empty { what, .. } if what == "t"), "{e}");
        let e = time_series_figure(&path, &[0.0, 1.0], &[0.0, 1.0], &[0.0], &[0.0, 1.0], None).unwrap_err();
        assert!(msg(e).contains("output has 1 values but its time axis has 2"));

        // Nothing drawable on a log axis: zeros, negatives and NaN only.
        let bad = Series { name: "x".into(), t: vec![0.0, 1.0, 2.0], v: vec![0.0, -1.0, f64::NAN] };
        let e = input_error_figure(&path, &[bad], None).unwrap_err();
        assert!(matches!(e, PlotError::Empty { .. }), "{e}");
        assert!(!path.exists(), "no file is written on error");
    }

    #[test]
    fn nan_inf_and_negative_values_are_skipped_not_fatal() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..1000).map(|k| k as f64 * 0.01).collect();
        let v: Vec<f64> = (0..1000)
            .map(|k| match k % 7 {
                0 => f64::NAN,
                1 => -1e-3,
                2 => 0.0,
                3 => f64::INFINITY,
                4 => 1e-15, // below the floor: drawn on it
                _ => 1e-4 * (1.0 + k as f64),
            })
            .collect();
        let mut t_bad = t.clone();
        t_bad[10] = f64::NAN;
        let curves = vec![
            Series { name: "noisy".into(), t: t_bad.clone(), v: v.clone() },
            Series { name: "all NaN".into(), t: t.clone(), v: vec![f64::NAN; 1000] },
        ];
        let p = dir.path().join("a.png");
        input_error_figure(&p, &curves, Some(f64::NAN)).unwrap();
        assert_figure(&p);
        assert_eq!(log_axis(&p, &curves).unwrap(), YAxis::Log { lo: LOG_FLOOR, hi: 0.1 });
        let p = dir.path().join("b.png");
        tracking_error_figure(&p, &curves, Some(f64::INFINITY)).unwrap();
        // Its first curve is drawn wide and this one zig-zags over the whole range every
        // sample, so it may cover most of the background: only check it is a whole figure.
        let (w, h, rgb) = decode(&p);
        assert_eq!((w, h), (WIDTH, HEIGHT));
        assert!(count(&rgb, WHITE) < rgb.len() / 3, "not blank");
        let p = dir.path().join("c.png");
        time_series_figure(&p, &t_bad, &v, &v, &v, Some(-3.0)).unwrap();
        assert_figure(&p);
    }

    #[test]
    fn log_floor_follows_the_data_but_not_below_1e_12() {
        let p = Path::new("x.png");
        let c = |v: Vec<f64>| vec![Series { name: "c".into(), t: (0..v.len()).map(|k| k as f64).collect(), v }];
        assert_eq!(log_axis(p, &c(vec![3e-6, 2e-2])).unwrap(), YAxis::Log { lo: 1e-6, hi: 1e-1 });
        assert_eq!(log_axis(p, &c(vec![1e-13, 2e-2])).unwrap(), YAxis::Log { lo: 1e-12, hi: 1e-1 });
        // A single value still gets a decade.
        assert_eq!(log_axis(p, &c(vec![1e-4])).unwrap(), YAxis::Log { lo: 1e-4, hi: 1e-3 });
    }

    #[test]
    fn decimation_bounds_the_points_and_keeps_spikes() {
        let n = 100_000;
        let t: Vec<f64> = (0..n).map(|k| k as f64).collect();
        let mut v: Vec<f64> = (0..n).map(|k| 1.0 + 0.01 * (k as f64 * 0.1).sin()).collect();
        v[54_321] = 50.0;
        v[77_777] = -20.0;
        let segs = segments(&t, &v, Some);
        assert_eq!(segs.len(), 1);
        let s = &segs[0];
        assert!(s.len() <= 2 * MAX_BUCKETS, "{} points", s.len());
        assert!(s.contains(&(54_321.0, 50.0)) && s.contains(&(77_777.0, -20.0)));
        assert!(s.windows(2).all(|w| w[0].0 < w[1].0), "time order kept");
        // Short curves are untouched; invalid points split the line.
        let segs = segments(&[0.0, 1.0, 2.0, 3.0], &[1.0, f64::NAN, 2.0, 3.0], |v| v.is_finite().then_some(v));
        assert_eq!(segs, vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]);
    }

    #[test]
    fn a_missing_directory_is_an_io_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("no/such/dir/fig.png");
        let e = input_error_figure(&path, &[decaying("c", 10, 1.0, 0.1)], None).unwrap_err();
        assert!(matches!(e, PlotError::Io { .. }), "{e}");
        assert!(e.to_string().contains("fig.png"), "{e}");
    }

    #[test]
    fn tick_labels_are_readable() {
        assert_eq!(log_label(1e-5), "1e-5");
        assert_eq!(log_label(1.0), "1e0");
        assert_eq!(log_label(3e-5), "");
        assert_eq!(linear_label(2.5, 0.5), "2.5");
        assert_eq!(linear_label(0.25, 0.05), "0.25");
        assert_eq!(linear_label(3.0, 0.9999), "3");
        assert_eq!(t_cut_label(40.0), "t_cut = 40 s");
        assert_eq!(linear_label(40.0, 10.0), "40");
        assert_eq!(linear_label(0.0, 0.1), "0");
        assert_eq!(linear_label(2e-5, 1e-5), "2.0e-5");
    }
}
