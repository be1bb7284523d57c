//! `hmmlfm plot segmentation|missing|covariance|fit … -o FILE.svg|FILE.png`: figures drawn with
//! plotters. Text uses the DejaVu Sans font compiled into the binary (`assets/`), so a PNG does
//! not depend on the fonts of the machine; an SVG names the family and leaves it to the viewer.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::error::CliError;
use crate::output::Output;
use lfm_kernel::io::FileKind;
use lfm_kernel::{HmmLfm, OutputPrediction};

use super::args::{FigureArgs, PlotArgs, PlotCovarianceArgs, PlotDataArgs, PlotFitArgs, PlotKind};
use super::common::{inputs_for_model, load_model, note, read_options};
use super::predict::missing_indices;

/// DejaVu Sans (Bitstream Vera licence, `crates/cli/assets/DejaVuSans-LICENSE.txt`).
const FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// The Okabe–Ito palette without black: distinguishable with the common colour-vision
/// deficiencies. State `k` gets `PALETTE[k % 7]`.
const PALETTE: [RGBColor; 7] = [
    RGBColor(0, 114, 178),   // blue
    RGBColor(230, 159, 0),   // orange
    RGBColor(0, 158, 115),   // bluish green
    RGBColor(204, 121, 167), // reddish purple
    RGBColor(86, 180, 233),  // sky blue
    RGBColor(213, 94, 0),    // vermillion
    RGBColor(240, 228, 66),  // yellow
];

fn state_colour(k: usize) -> RGBColor {
    PALETTE[k % PALETTE.len()]
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // the bytes are a valid TrueType font (checked by the tests that draw every figure)
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// SVG or PNG, from the file name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Image {
    Svg,
    Png,
}

fn image_kind(path: &Path) -> Result<Image, CliError> {
    match path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("svg") => Ok(Image::Svg),
        Some("png") => Ok(Image::Png),
        _ => Err(CliError::usage(format!(
            "-o {}: expected a file name ending in .svg or .png",
            path.display()
        ))),
    }
}

type DrawResult = Result<(), String>;

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Draws with `$draw` (a function generic over the backend) on an SVG or a PNG and returns the
/// file's bytes.
macro_rules! render {
    ($kind:expr, $size:expr, $draw:expr) => {
        (|| -> Result<Vec<u8>, String> {
            let (w, h): (u32, u32) = $size;
            match $kind {
                Image::Svg => {
                    let mut text = String::new();
                    {
                        let root = SVGBackend::with_string(&mut text, (w, h)).into_drawing_area();
                        $draw(&root)?;
                        root.present().map_err(err)?;
                    }
                    Ok(text.into_bytes())
                }
                Image::Png => {
                    let mut rgb = vec![255u8; w as usize * h as usize * 3];
                    {
                        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
                        $draw(&root)?;
                        root.present().map_err(err)?;
                    }
                    encode_png(&rgb, w, h)
                }
            }
        })()
    };
}

fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(err)?;
        writer.write_image_data(rgb).map_err(err)?;
    }
    Ok(out)
}

fn size(f: &FigureArgs, default_height: usize) -> Result<(u32, u32), CliError> {
    let h = f.height.unwrap_or(default_height.min(20_000));
    let w = f.width;
    if !(300..=20_000).contains(&w) {
        return Err(CliError::usage(format!(
            "--width {w}: expected 300 to 20000 pixels"
        )));
    }
    if !(200..=20_000).contains(&h) {
        return Err(CliError::usage(format!(
            "--height {h}: expected 200 to 20000 pixels"
        )));
    }
    Ok((w as u32, h as u32))
}

/// The range of the finite values of `v`, padded by 5 % (± 1, or ± 5 % of the value, when they
/// are all equal; `-1 … 1` without any).
fn padded_range(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = v
        .filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
    if lo > hi {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    let pad = if span > 1e-12 * hi.abs().max(lo.abs()) && span.is_finite() {
        0.05 * span
    } else {
        0.05 * hi.abs().max(1.0)
    };
    (lo - pad, hi + pad)
}

fn write_figure(
    output: &Output,
    bytes: Result<Vec<u8>, String>,
    what: &str,
) -> Result<(), CliError> {
    let bytes = bytes.map_err(|e| CliError::internal(format!("cannot draw the figure: {e}")))?;
    output.write(&bytes)?;
    note(format!(
        "{what} drawn to {}",
        output
            .path()
            .map_or("stdout".into(), |p| p.display().to_string())
    ));
    Ok(())
}

/// Runs `plot`.
pub fn run(a: PlotArgs) -> Result<(), CliError> {
    register_font();
    match a.kind {
        PlotKind::Segmentation(d) => data_figure(d, false),
        PlotKind::Missing(d) => data_figure(d, true),
        PlotKind::Covariance(c) => covariance_figure(c),
        PlotKind::Fit(f) => fit_figure(f),
    }
}

/// One sequence of a data file with its prediction.
struct Panels<'a> {
    outputs: &'a [String],
    /// Frames of the sequence (user units), row-major `F × D`.
    values: Vec<f64>,
    prediction: OutputPrediction,
    /// Seconds per frame, if known.
    dt: Option<f64>,
    /// Outputs drawn (all, or the missing ones).
    shown: Vec<usize>,
    missing: bool,
    title: String,
}

fn data_figure(a: PlotDataArgs, missing_kind: bool) -> Result<(), CliError> {
    let output = Output::from_arg(Some(&a.figure.output));
    let kind = image_kind(&a.figure.output)?;
    output.check_destination([a.model.as_path()])?;
    let model = load_model(&a.model, None)?;
    let names: Vec<String> = a.missing.iter().map(|s| s.trim().to_string()).collect();
    if missing_kind && names.is_empty() {
        return Err(CliError::usage(
            "plot missing needs --missing NAME,… (the outputs to predict from the others)",
        ));
    }
    let missing = missing_indices(&names, model.outputs())?;
    let read = read_options(a.input)?;
    let amc_rate = read.amc_rate;
    let resampled = read.resample;
    let inputs = inputs_for_model(&model, std::slice::from_ref(&a.file), read)?;
    output.check_destination(inputs.files_read.iter().map(PathBuf::as_path))?;
    let seq = match &a.sequence {
        None => &inputs.sequences[0],
        Some(want) => inputs
            .sequences
            .iter()
            .find(|s| s.name == *want || s.name.rsplit_once('#').is_some_and(|(_, id)| id == want))
            .ok_or_else(|| {
                CliError::usage(format!(
                    "--sequence {want}: not a sequence of {} (its sequences: {})",
                    a.file.display(),
                    inputs
                        .sequences
                        .iter()
                        .map(|s| s.name.rsplit_once('#').map_or(s.name.as_str(), |x| x.1))
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?,
    };
    if a.sequence.is_none() && inputs.sequences.len() > 1 {
        note(format!(
            "{} has {} sequences; drawing the first, {} (--sequence NAME for another)",
            a.file.display(),
            inputs.sequences.len(),
            seq.name
        ));
    }
    let prediction = model
        .predict_outputs(&seq.trajectory, &missing)
        .map_err(|e| CliError::from_lfm(&seq.name, &e))?;
    let rate = a
        .rate
        .or(resampled)
        .or_else(|| (FileKind::of(&a.file) == FileKind::Amc).then_some(amc_rate));
    let d = model.outputs().len();
    let shown: Vec<usize> = if missing_kind {
        missing.clone()
    } else {
        (0..d).collect()
    };
    let title = if missing_kind {
        format!(
            "{}: {} predicted from the other outputs",
            seq.name,
            names.join(", ")
        )
    } else if missing.is_empty() {
        format!("{}: Viterbi states and predictive mean ± 2 sd", seq.name)
    } else {
        format!(
            "{}: Viterbi states and predictive mean ± 2 sd ({} unobserved)",
            seq.name,
            names.join(", ")
        )
    };
    let panels = Panels {
        outputs: model.outputs(),
        values: seq.trajectory.as_slice().to_vec(),
        prediction,
        dt: rate.map(|r| 1.0 / r),
        shown,
        missing: missing_kind,
        title,
    };
    let size = size(&a.figure, 60 + 200 * panels.shown.len())?;
    let bytes = render!(kind, size, |root| draw_panels(root, &panels, &model));
    write_figure(
        &output,
        bytes,
        if missing_kind {
            "missing-output figure"
        } else {
            "segmentation figure"
        },
    )
}

fn draw_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    p: &Panels<'_>,
    model: &HmmLfm,
) -> DrawResult {
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&p.title, ("sans-serif", 20)).map_err(err)?;
    let (legend, root) = root.split_vertically(28);
    let mut items: Vec<(String, ShapeStyle)> = Vec::new();
    if p.missing {
        items.push(("true value".into(), BLACK.stroke_width(1)));
    } else {
        for z in 0..model.n_states() {
            items.push((format!("state {z}"), state_colour(z).stroke_width(3)));
        }
    }
    let mean_style = if p.missing {
        state_colour(0).stroke_width(2)
    } else {
        BLACK.mix(0.6).stroke_width(1)
    };
    items.push(("predictive mean".into(), mean_style));
    items.push(("± 2 sd".into(), BLACK.mix(0.12).filled()));
    items.push(("segment boundary".into(), BLACK.mix(0.2).stroke_width(1)));
    draw_legend(&legend, &items)?;
    let frames = p.prediction.n_frames();
    let d = p.outputs.len();
    let x = |f: usize| p.dt.map_or(f as f64, |dt| f as f64 * dt);
    let x_desc = if p.dt.is_some() { "time (s)" } else { "frame" };
    let frames_axis = |v: &f64| format!("{v:.0}");
    let starts = &p.prediction.segment_starts;
    let areas = root.split_evenly((p.shown.len(), 1));
    for (panel, (&o, area)) in p.shown.iter().zip(areas.iter()).enumerate() {
        let last = panel + 1 == p.shown.len();
        let truth: Vec<f64> = (0..frames).map(|f| p.values[f * d + o]).collect();
        let lo_hi = |f: usize| {
            let (m, s) = (p.prediction.mean_at(f, o), p.prediction.sd_at(f, o));
            (m - 2.0 * s, m + 2.0 * s)
        };
        let (ya, yb) = padded_range(
            truth
                .iter()
                .copied()
                .chain((0..frames).flat_map(|f| [lo_hi(f).0, lo_hi(f).1])),
        );
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(if last { 36 } else { 22 })
            .y_label_area_size(64)
            .build_cartesian_2d(x(0)..x(frames.saturating_sub(1)), ya..yb)
            .map_err(err)?;
        let mut mesh = chart.configure_mesh();
        mesh.y_desc(p.outputs[o].as_str())
            .label_style(("sans-serif", 13))
            .disable_x_mesh()
            .light_line_style(WHITE.mix(0.0));
        if p.dt.is_none() {
            mesh.x_label_formatter(&frames_axis);
        }
        if last {
            mesh.x_desc(x_desc);
        }
        mesh.draw().map_err(err)?;
        // the ± 2 sd band
        let mut band: Vec<(f64, f64)> = (0..frames).map(|f| (x(f), lo_hi(f).1)).collect();
        band.extend((0..frames).rev().map(|f| (x(f), lo_hi(f).0)));
        chart
            .draw_series(std::iter::once(Polygon::new(
                band,
                BLACK.mix(0.12).filled(),
            )))
            .map_err(err)?;
        // segment boundaries
        chart
            .draw_series(
                starts
                    .iter()
                    .copied()
                    .chain(std::iter::once(frames - 1))
                    .map(|f| {
                        PathElement::new(
                            vec![(x(f), ya), (x(f), yb)],
                            BLACK.mix(0.2).stroke_width(1),
                        )
                    }),
            )
            .map_err(err)?;
        // the predictive mean
        chart
            .draw_series(LineSeries::new(
                (0..frames).map(|f| (x(f), p.prediction.mean_at(f, o))),
                mean_style,
            ))
            .map_err(err)?;
        // the data, coloured by the Viterbi state of each segment
        for (n, &z) in p.prediction.segment_states.iter().enumerate() {
            let (a, b) = (starts[n], starts.get(n + 1).map_or(frames - 1, |&e| e));
            let style = if p.missing {
                BLACK.stroke_width(1)
            } else {
                state_colour(z).stroke_width(2)
            };
            // a missing value breaks the line; a value between two missing ones is a dot
            for run in observed_runs(a..=b, |f| truth[f]) {
                if let [f] = run[..] {
                    chart
                        .draw_series(std::iter::once(Circle::new(
                            (x(f), truth[f]),
                            2,
                            style.filled(),
                        )))
                        .map_err(err)?;
                } else {
                    chart
                        .draw_series(LineSeries::new(
                            run.iter().map(|&f| (x(f), truth[f])),
                            style,
                        ))
                        .map_err(err)?;
                }
            }
        }
    }
    Ok(())
}

/// The runs of consecutive frames of `frames` whose value is not missing.
fn observed_runs(
    frames: std::ops::RangeInclusive<usize>,
    value: impl Fn(usize) -> f64,
) -> Vec<Vec<usize>> {
    let mut runs: Vec<Vec<usize>> = Vec::new();
    let mut current = Vec::new();
    for f in frames {
        if value(f).is_nan() {
            if !current.is_empty() {
                runs.push(std::mem::take(&mut current));
            }
        } else {
            current.push(f);
        }
    }
    if !current.is_empty() {
        runs.push(current);
    }
    runs
}

/// A row of legend entries (a line or a swatch, then the label) across `area`.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    items: &[(String, ShapeStyle)],
) -> DrawResult {
    let font: TextStyle = ("sans-serif", 14).into_font().into();
    let mut x = 72;
    for (label, style) in items {
        if style.filled {
            area.draw(&Rectangle::new([(x, 8), (x + 22, 20)], *style))
                .map_err(err)?;
        } else {
            area.draw(&PathElement::new(vec![(x, 14), (x + 22, 14)], *style))
                .map_err(err)?;
        }
        area.draw(&Text::new(label.clone(), (x + 28, 6), font.clone()))
            .map_err(err)?;
        let (w, _) = area.estimate_text_size(label, &font).map_err(err)?;
        x += 28 + w as i32 + 24;
    }
    Ok(())
}

/// A diverging colour for `v` in `[-1, 1]`: blue (−1) through white (0) to vermillion (+1).
fn diverging(v: f64) -> RGBColor {
    let v = v.clamp(-1.0, 1.0);
    let (end, t) = if v < 0.0 {
        ((0.0, 114.0, 178.0), -v)
    } else {
        ((213.0, 94.0, 0.0), v)
    };
    let mix = |c: f64| (255.0 + (c - 255.0) * t).round() as u8;
    RGBColor(mix(end.0), mix(end.1), mix(end.2))
}

fn covariance_figure(a: PlotCovarianceArgs) -> Result<(), CliError> {
    let output = Output::from_arg(Some(&a.figure.output));
    let kind = image_kind(&a.figure.output)?;
    output.check_destination([a.model.as_path()])?;
    let model = load_model(&a.model, None)?;
    let mats =
        super::covariance::state_matrices(&model, &a.model, a.state, a.conditional, a.correlation)?;
    let scale = mats
        .iter()
        .flat_map(|(_, c)| c.matrix.iter())
        .fold(0.0_f64, |m, v| m.max(v.abs()));
    let cols = mats.len().min(3);
    let rows = mats.len().div_ceil(cols);
    let title = format!(
        "{} of one segment{} ({})",
        if a.correlation {
            "Correlation"
        } else {
            "Covariance"
        },
        if a.conditional {
            " given its first sample"
        } else {
            ""
        },
        if a.correlation {
            "outputs × sample locations, time-major".to_string()
        } else {
            "squared data units; outputs × sample locations, time-major".to_string()
        }
    );
    let size = size(&a.figure, 60 + 330 * rows)?;
    let fig = CovFigure {
        title,
        mats,
        scale,
        rows,
        cols,
    };
    let bytes = render!(kind, size, |root| draw_covariance(root, &fig));
    write_figure(&output, bytes, "covariance figure")
}

struct CovFigure {
    title: String,
    mats: Vec<(usize, lfm_kernel::SegmentCovariance)>,
    scale: f64,
    rows: usize,
    cols: usize,
}

fn draw_covariance<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &CovFigure) -> DrawResult {
    let (title, mats, scale, rows, cols) = (&f.title, &f.mats, f.scale, f.rows, f.cols);
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(err)?;
    let (grid, bar) = root.split_horizontally(root.dim_in_pixel().0 as i32 - 110);
    let cells = grid.split_evenly((rows, cols));
    for ((s, c), area) in mats.iter().zip(cells.iter()) {
        let n = c.dim();
        let mut chart = ChartBuilder::on(area)
            .margin(10)
            .caption(format!("state {s}"), ("sans-serif", 15))
            .build_cartesian_2d(0.0..n as f64, n as f64..0.0)
            .map_err(err)?;
        chart
            .draw_series(
                (0..n)
                    .flat_map(|i| (0..n).map(move |j| (i, j)))
                    .map(|(i, j)| {
                        let v = c.matrix[i * n + j] / if scale > 0.0 { scale } else { 1.0 };
                        Rectangle::new(
                            [(j as f64, i as f64), (j as f64 + 1.0, i as f64 + 1.0)],
                            diverging(v).filled(),
                        )
                    }),
            )
            .map_err(err)?;
    }
    // the colour bar
    let mut chart = ChartBuilder::on(&bar)
        .margin_top(40)
        .margin_bottom(40)
        .margin_right(10)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, -scale..scale)
        .map_err(err)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .disable_x_axis()
        .light_line_style(WHITE.mix(0.0))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(err)?;
    let steps = 100;
    chart
        .draw_series((0..steps).map(|i| {
            let (a, b) = (
                -scale + 2.0 * scale * i as f64 / steps as f64,
                -scale + 2.0 * scale * (i + 1) as f64 / steps as f64,
            );
            let v = (a + b) / 2.0 / if scale > 0.0 { scale } else { 1.0 };
            Rectangle::new([(0.0, a), (1.0, b)], diverging(v).filled())
        }))
        .map_err(err)?;
    Ok(())
}

fn fit_figure(a: PlotFitArgs) -> Result<(), CliError> {
    let output = Output::from_arg(Some(&a.figure.output));
    let kind = image_kind(&a.figure.output)?;
    output.check_destination([a.model.as_path()])?;
    let model = load_model(&a.model, None)?;
    let Some(info) = model.fit_info() else {
        return Err(CliError::usage(format!(
            "{}: the model has no fit record (written by something other than `hmmlfm fit`)",
            a.model.display()
        )));
    };
    let history = info.history.clone();
    if history.is_empty() {
        return Err(CliError::usage(format!(
            "{}: the fit record has no log-likelihood history",
            a.model.display()
        )));
    }
    let units = if info.units == "data" {
        "log-likelihood (data units)"
    } else {
        "log-likelihood (model units)"
    };
    let title = format!(
        "EM: {} after {} iteration{}",
        info.termination,
        info.iterations,
        if info.iterations == 1 { "" } else { "s" }
    );
    let (lo, hi) = padded_range(history.iter().copied());
    let last = (history.len() - 1).max(1) as f64;
    let size = size(&a.figure, 500)?;
    let fig = FitFigure {
        title,
        units,
        history,
        lo,
        hi,
        last,
    };
    let bytes = render!(kind, size, |root| draw_fit(root, &fig));
    write_figure(&output, bytes, "fit figure")
}

struct FitFigure {
    title: String,
    units: &'static str,
    history: Vec<f64>,
    lo: f64,
    hi: f64,
    last: f64,
}

fn draw_fit<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, f: &FitFigure) -> DrawResult {
    let (title, units, history, last) = (&f.title, f.units, &f.history, f.last);
    root.fill(&WHITE).map_err(err)?;
    let mut chart = ChartBuilder::on(root)
        .margin(12)
        .caption(title, ("sans-serif", 18))
        .x_label_area_size(40)
        .y_label_area_size(90)
        .build_cartesian_2d(0.0..last, f.lo..f.hi)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("EM iteration (M-steps; 0 is the starting model)")
        .y_desc(units)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            history.iter().enumerate().map(|(i, &v)| (i as f64, v)),
            state_colour(0).stroke_width(2),
        ))
        .map_err(err)?;
    chart
        .draw_series(
            history
                .iter()
                .enumerate()
                .map(|(i, &v)| Circle::new((i as f64, v), 3, state_colour(0).filled())),
        )
        .map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::observed_runs;

    #[test]
    fn missing_values_split_the_data_into_runs() {
        let v = [1.0, f64::NAN, 2.0, 3.0, f64::NAN, f64::NAN, 4.0];
        assert_eq!(
            observed_runs(0..=6, |f| v[f]),
            vec![vec![0], vec![2, 3], vec![6]]
        );
        assert!(observed_runs(1..=1, |f| v[f]).is_empty());
    }
}
