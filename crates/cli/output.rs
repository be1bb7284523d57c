//! Result files (`docs/format.md`) and how they are written: to stdout, or to a temporary file in the
//! destination's folder that is renamed over the destination only once it is complete, so a
//! failed command leaves no partial output. An output that is also an input is refused.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::CliError;

/// Where results go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Output {
    /// Standard output.
    Stdout,
    /// A file, written atomically.
    File(PathBuf),
}

impl Output {
    /// `-o PATH`, or stdout without it (`-` is stdout too).
    pub fn from_arg(path: Option<&Path>) -> Self {
        match path {
            Some(p) if p.as_os_str() != "-" => Self::File(p.to_path_buf()),
            _ => Self::Stdout,
        }
    }

    /// The file, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Stdout => None,
            Self::File(p) => Some(p),
        }
    }

    /// Checks the destination before any work is done: its folder must exist, it must not be
    /// a folder, and it must not be one of `inputs` (the same file after resolving links).
    ///
    /// # Errors
    /// A usage error naming the path (and the input it would overwrite).
    pub fn check_destination<'a>(
        &self,
        inputs: impl IntoIterator<Item = &'a Path>,
    ) -> Result<(), CliError> {
        self.check_destination_of("-o", inputs)
    }

    /// [`Output::check_destination`] for the output of another flag (`--table`).
    ///
    /// # Errors
    /// As [`Output::check_destination`], naming `flag`.
    pub fn check_destination_of<'a>(
        &self,
        flag: &str,
        inputs: impl IntoIterator<Item = &'a Path>,
    ) -> Result<(), CliError> {
        let Self::File(out) = self else {
            return Ok(());
        };
        if out.is_dir() {
            return Err(CliError::usage(format!(
                "{flag} {}: is a folder; expected a file name",
                out.display()
            )));
        }
        let dir = match out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            return Err(CliError::usage(format!(
                "{flag} {}: the folder {} does not exist",
                out.display(),
                dir.display()
            )));
        }
        for input in inputs {
            if same_file(out, input) {
                return Err(CliError::usage(format!(
                    "{flag} {}: the output is also the input {}; refusing to overwrite an input",
                    out.display(),
                    input.display()
                )));
            }
        }
        Ok(())
    }

    /// Writes `bytes`: to stdout, or to a temporary file beside the destination that is then
    /// renamed over it.
    ///
    /// # Errors
    /// The destination's folder cannot be written (an input error naming it).
    pub fn write(&self, bytes: &[u8]) -> Result<(), CliError> {
        match self {
            Self::Stdout => {
                let mut out = std::io::stdout().lock();
                match out.write_all(bytes).and_then(|()| out.flush()) {
                    Ok(()) => Ok(()),
                    // `hmmlfm … | head`: the reader went away, nothing more to do
                    Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
                    Err(e) => Err(CliError::input(format!("cannot write to stdout: {e}"))),
                }
            }
            Self::File(path) => write_atomic("-o", path, bytes),
        }
    }

    /// [`Output::write`] for the output of another flag (`--table`).
    ///
    /// # Errors
    /// As [`Output::write`], naming `flag`.
    pub fn write_of(&self, flag: &str, bytes: &[u8]) -> Result<(), CliError> {
        match self {
            Self::Stdout => self.write(bytes),
            Self::File(path) => write_atomic(flag, path, bytes),
        }
    }
}

/// Whether two output names are the same file: their folders resolve to the same folder and
/// their file names are equal (neither needs to exist yet), or they are the same existing file.
pub fn same_destination(a: &Path, b: &Path) -> bool {
    if same_file(a, b) {
        return true;
    }
    let folder = |p: &Path| match p.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok(),
        _ => Path::new(".").canonicalize().ok(),
    };
    a.file_name() == b.file_name() && folder(a).is_some() && folder(a) == folder(b)
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) if x == y => return true,
        (Err(_), _) | (_, Err(_)) => return false,
        _ => {}
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (a.metadata(), b.metadata()) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
    }
    false
}

fn write_atomic(flag: &str, path: &Path, bytes: &[u8]) -> Result<(), CliError> {
    lfm_kernel::io::write_atomic(path, bytes)
        .map_err(|e| CliError::input(format!("{flag} {}", e.message())))
}

/// Result file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// Comma-separated values with a header row.
    Csv,
    /// JSON.
    Json,
}

impl Format {
    /// The explicit `--format`, or JSON when the output file ends in `.json`, else CSV.
    pub fn choose(explicit: Option<Self>, output: &Output) -> Self {
        explicit.unwrap_or_else(|| match output.path().and_then(|p| p.extension()) {
            Some(e) if e.eq_ignore_ascii_case("json") => Self::Json,
            _ => Self::Csv,
        })
    }
}

/// A number as text that reads back to the same `f64`.
pub fn num(x: f64) -> String {
    format!("{x:?}")
}

fn csv_bytes(header: &[String], rows: impl IntoIterator<Item = Vec<String>>) -> Vec<u8> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header).expect("writing to memory");
    for r in rows {
        w.write_record(&r).expect("writing to memory");
    }
    w.into_inner().expect("writing to memory")
}

fn json_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    let mut v = serde_json::to_vec_pretty(value).expect("results serialise");
    v.push(b'\n');
    v
}

/// The segmentation of one sequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentResult {
    /// `FILE` or `FILE#ID`.
    pub sequence: String,
    /// One state per segment.
    pub states: Vec<usize>,
    /// `log p(Y, z*)` of the Viterbi path (the data's units).
    pub log_probability: f64,
    /// First frame of every segment (0-based, after `--skip-frames`).
    pub start_frames: Vec<usize>,
    /// Last frame of every segment (inclusive; the next segment's first).
    pub end_frames: Vec<usize>,
    /// Posterior state probabilities (`N × K`), with `--posteriors`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub posteriors: Option<Vec<Vec<f64>>>,
}

/// Segmentation CSV: `sequence,segment,start_frame,end_frame,state[,p_0…p_{K−1}]`;
/// `end_frame` inclusive (`start_frame + S − 1` for fixed-length segments).
pub fn segmentation_csv(results: &[SegmentResult], n_states: usize) -> Vec<u8> {
    let posteriors = results.iter().any(|r| r.posteriors.is_some());
    let mut header: Vec<String> = ["sequence", "segment", "start_frame", "end_frame", "state"]
        .map(String::from)
        .to_vec();
    if posteriors {
        header.extend((0..n_states).map(|k| format!("p_{k}")));
    }
    let rows = results.iter().flat_map(|r| {
        (0..r.states.len()).map(move |n| {
            let mut row = vec![
                r.sequence.clone(),
                n.to_string(),
                r.start_frames[n].to_string(),
                r.end_frames[n].to_string(),
                r.states[n].to_string(),
            ];
            if let Some(p) = &r.posteriors {
                row.extend(p[n].iter().map(|&x| num(x)));
            }
            row
        })
    });
    csv_bytes(&header, rows)
}

/// Segmentation JSON: `{"sequences": [{"sequence", "states", "log_probability",
/// "start_frames", "end_frames", "posteriors"?}]}`.
pub fn segmentation_json(results: &[SegmentResult]) -> Vec<u8> {
    #[derive(Serialize)]
    struct File<'a> {
        sequences: &'a [SegmentResult],
    }
    json_bytes(&File { sequences: results })
}

/// One segment's score (`--per segment`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentScore {
    /// Segment index.
    pub segment: usize,
    /// First frame (0-based, after `--skip-frames`).
    pub start_frame: usize,
    /// Last frame (inclusive).
    pub end_frame: usize,
    /// The Viterbi state.
    pub state: usize,
    /// `log p(y_n | y_<n)` (the data's units).
    pub log_likelihood: f64,
}

/// The score of one sequence.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScoreResult {
    /// `FILE` or `FILE#ID`.
    pub sequence: String,
    /// Number of segments.
    pub segments: usize,
    /// Frames scored (`docs/model.md`: `N(S−1)` in condition mode, `N·S` in joint mode).
    pub frames: usize,
    /// Values the density covers (frames × outputs).
    pub values: usize,
    /// `log p(Y)` of the data in their units.
    pub log_likelihood: f64,
    /// `log_likelihood / frames`.
    pub per_frame: f64,
    /// Per-segment figures, with `--per segment`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub per_segment: Option<Vec<SegmentScore>>,
}

/// Scores CSV: `sequence,segments,frames,values,log_likelihood,per_frame`, or with
/// `--per segment` `sequence,segment,start_frame,end_frame,state,log_likelihood`.
pub fn scores_csv(results: &[ScoreResult]) -> Vec<u8> {
    if results.iter().any(|r| r.per_segment.is_some()) {
        let header = [
            "sequence",
            "segment",
            "start_frame",
            "end_frame",
            "state",
            "log_likelihood",
        ]
        .map(String::from);
        let rows = results.iter().flat_map(|r| {
            r.per_segment.iter().flatten().map(move |p| {
                vec![
                    r.sequence.clone(),
                    p.segment.to_string(),
                    p.start_frame.to_string(),
                    p.end_frame.to_string(),
                    p.state.to_string(),
                    num(p.log_likelihood),
                ]
            })
        });
        return csv_bytes(&header, rows);
    }
    let header = [
        "sequence",
        "segments",
        "frames",
        "values",
        "log_likelihood",
        "per_frame",
    ]
    .map(String::from);
    csv_bytes(
        &header,
        results.iter().map(|r| {
            vec![
                r.sequence.clone(),
                r.segments.to_string(),
                r.frames.to_string(),
                r.values.to_string(),
                num(r.log_likelihood),
                num(r.per_frame),
            ]
        }),
    )
}

/// The totals of a score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScoreTotal {
    /// Sum of the sequences' log-likelihoods.
    pub log_likelihood: f64,
    /// Values covered.
    pub values: usize,
    /// Frames scored.
    pub frames: usize,
}

impl ScoreTotal {
    /// The totals of `results`.
    pub fn of(results: &[ScoreResult]) -> Self {
        Self {
            log_likelihood: results.iter().map(|r| r.log_likelihood).sum(),
            values: results.iter().map(|r| r.values).sum(),
            frames: results.iter().map(|r| r.frames).sum(),
        }
    }
}

/// Scores JSON: `{"sequences": [...], "total": {"log_likelihood", "values", "frames"}}`.
pub fn scores_json(results: &[ScoreResult]) -> Vec<u8> {
    #[derive(Serialize)]
    struct File<'a> {
        sequences: &'a [ScoreResult],
        total: ScoreTotal,
    }
    json_bytes(&File {
        sequences: results,
        total: ScoreTotal::of(results),
    })
}

/// Samples CSV: `sequence,frame,state,<outputs>` (values as given, i.e. user units). Each
/// frame carries its segment's state; a frame shared by two segments carries the later one's.
pub fn samples_csv(
    outputs: &[String],
    samples: &[(lfm_kernel::Trajectory, Vec<lfm_kernel::Segment>)],
) -> Vec<u8> {
    let mut header: Vec<String> = ["sequence", "frame", "state"].map(String::from).to_vec();
    header.extend(outputs.iter().cloned());
    let rows = samples.iter().enumerate().flat_map(|(i, (y, segs))| {
        let mut z = vec![0usize; y.n_frames()];
        for s in segs {
            let end = (s.start + s.frames).min(z.len());
            z[s.start.min(end)..end].fill(s.state);
        }
        (0..y.n_frames()).map(move |f| {
            let mut row = vec![i.to_string(), f.to_string(), z[f].to_string()];
            row.extend(y.frame(f).iter().map(|&x| num(x)));
            row
        })
    });
    csv_bytes(&header, rows)
}

/// The predictions of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictResult {
    /// `FILE` or `FILE#ID`.
    pub sequence: String,
    /// What the library predicted (user units).
    pub prediction: lfm_kernel::OutputPrediction,
}

/// Predictions CSV: `sequence,frame,state,` then `<output>_mean,<output>_sd` per output.
pub fn predictions_csv(results: &[PredictResult], outputs: &[String]) -> Vec<u8> {
    let mut header: Vec<String> = ["sequence", "frame", "state"].map(String::from).to_vec();
    for o in outputs {
        header.push(format!("{o}_mean"));
        header.push(format!("{o}_sd"));
    }
    let d = outputs.len();
    let rows = results.iter().flat_map(|r| {
        let p = &r.prediction;
        (0..p.n_frames()).map(move |f| {
            let mut row = vec![r.sequence.clone(), f.to_string(), p.states[f].to_string()];
            for o in 0..d {
                row.push(num(p.mean[f * d + o]));
                row.push(num(p.sd[f * d + o]));
            }
            row
        })
    });
    csv_bytes(&header, rows)
}

/// Predictions JSON: `{"outputs", "missing", "sequences": [{"sequence", "states",
/// "log_probability", "mean", "sd", "sd_noise_free"}]}`, matrices frames × outputs.
pub fn predictions_json(
    results: &[PredictResult],
    outputs: &[String],
    missing: &[String],
) -> Vec<u8> {
    #[derive(Serialize)]
    struct Sequence<'a> {
        sequence: &'a str,
        states: &'a [usize],
        log_probability: f64,
        mean: Vec<&'a [f64]>,
        sd: Vec<&'a [f64]>,
        sd_noise_free: Vec<&'a [f64]>,
    }
    #[derive(Serialize)]
    struct File<'a> {
        outputs: &'a [String],
        missing: &'a [String],
        sequences: Vec<Sequence<'a>>,
    }
    let d = outputs.len();
    let sequences = results
        .iter()
        .map(|r| {
            let p = &r.prediction;
            Sequence {
                sequence: &r.sequence,
                states: &p.states,
                log_probability: p.log_probability,
                mean: p.mean.chunks(d).collect(),
                sd: p.sd.chunks(d).collect(),
                sd_noise_free: p.sd_noise_free.chunks(d).collect(),
            }
        })
        .collect();
    json_bytes(&File {
        outputs,
        missing,
        sequences,
    })
}

/// Covariance CSV: `state,row,row_time,row_output,col,col_time,col_output,value`.
pub fn covariances_csv(
    mats: &[(usize, lfm_kernel::SegmentCovariance)],
    outputs: &[String],
) -> Vec<u8> {
    let header: Vec<String> = [
        "state",
        "row",
        "row_time",
        "row_output",
        "col",
        "col_time",
        "col_output",
        "value",
    ]
    .map(String::from)
    .to_vec();
    let rows = mats.iter().flat_map(|(k, c)| {
        let n = c.dim();
        (0..n * n).map(move |ij| {
            let (i, j) = (ij / n, ij % n);
            vec![
                k.to_string(),
                i.to_string(),
                num(c.times[i]),
                outputs[c.outputs[i]].clone(),
                j.to_string(),
                num(c.times[j]),
                outputs[c.outputs[j]].clone(),
                num(c.at(i, j)),
            ]
        })
    });
    csv_bytes(&header, rows)
}

/// Covariance JSON: `{"outputs", "conditional", "correlation", "states": [{"state", "times",
/// "outputs", "matrix"}]}`.
pub fn covariances_json(
    mats: &[(usize, lfm_kernel::SegmentCovariance)],
    outputs: &[String],
    conditional: bool,
    correlation: bool,
) -> Vec<u8> {
    #[derive(Serialize)]
    struct State<'a> {
        state: usize,
        times: &'a [f64],
        outputs: Vec<&'a str>,
        matrix: Vec<&'a [f64]>,
    }
    #[derive(Serialize)]
    struct File<'a> {
        outputs: &'a [String],
        conditional: bool,
        correlation: bool,
        states: Vec<State<'a>>,
    }
    let states = mats
        .iter()
        .map(|(k, c)| State {
            state: *k,
            times: &c.times,
            outputs: c.outputs.iter().map(|&o| outputs[o].as_str()).collect(),
            matrix: c.matrix.chunks(c.dim()).collect(),
        })
        .collect();
    json_bytes(&File {
        outputs,
        conditional,
        correlation,
        states,
    })
}

/// The classification of one sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassifyResult {
    /// `FILE` or `FILE#ID`.
    pub sequence: String,
    /// The index of its `--labels` label, if any.
    pub true_label: Option<usize>,
    /// What the library computed.
    pub classification: lfm_kernel::Classification,
}

/// The confusion matrix of the labelled sequences.
#[derive(Debug, Clone, PartialEq)]
pub struct Confusion {
    /// `counts[true][chosen]`.
    pub counts: Vec<Vec<usize>>,
    /// Sequences whose chosen label is the true one.
    pub right: usize,
    /// Labelled sequences.
    pub total: usize,
    /// `right / total` (NaN without labelled sequences).
    pub accuracy: f64,
}

impl Confusion {
    /// Counts over the results that have a true label.
    pub fn of(results: &[ClassifyResult], n_classes: usize) -> Self {
        let mut counts = vec![vec![0; n_classes]; n_classes];
        for r in results {
            if let Some(t) = r.true_label {
                counts[t][r.classification.label] += 1;
            }
        }
        let right = (0..n_classes).map(|k| counts[k][k]).sum();
        let total = counts.iter().flatten().sum();
        Self {
            counts,
            right,
            total,
            accuracy: right as f64 / total as f64,
        }
    }
}

/// Classification CSV: `sequence,label,frames,` then per model `log_likelihood_<NAME>`,
/// `per_frame_<NAME>`, `p_<NAME>`, and `true_label` with labels.
pub fn classes_csv(results: &[ClassifyResult], names: &[String], labels: bool) -> Vec<u8> {
    let mut header: Vec<String> = ["sequence", "label", "frames"].map(String::from).to_vec();
    for n in names {
        header.push(format!("log_likelihood_{n}"));
        header.push(format!("per_frame_{n}"));
        header.push(format!("p_{n}"));
    }
    if labels {
        header.push("true_label".into());
    }
    let rows = results.iter().map(|r| {
        let c = &r.classification;
        let mut row = vec![
            r.sequence.clone(),
            names[c.label].clone(),
            c.n_frames.to_string(),
        ];
        for k in 0..names.len() {
            row.push(num(c.log_likelihood[k]));
            row.push(num(c.per_frame[k]));
            row.push(num(c.posterior[k]));
        }
        if labels {
            row.push(r.true_label.map_or(String::new(), |t| names[t].clone()));
        }
        row
    });
    csv_bytes(&header, rows)
}

/// Classification JSON: `{"models", "results": [{"sequence", "label", "true_label"?,
/// "frames", "log_likelihood": {NAME: …}, "per_frame": {…}, "posterior": {…}}],
/// "confusion"?: {"labels", "counts"}, "accuracy"?}`.
pub fn classes_json(
    results: &[ClassifyResult],
    names: &[String],
    confusion: Option<&Confusion>,
) -> Vec<u8> {
    use serde_json::{Map, Value, json};
    let by_name = |v: &[f64]| -> Value {
        Value::Object(
            names
                .iter()
                .zip(v)
                .map(|(n, x)| (n.clone(), json!(x)))
                .collect::<Map<String, Value>>(),
        )
    };
    let res: Vec<Value> = results
        .iter()
        .map(|r| {
            let c = &r.classification;
            let mut o = json!({
                "sequence": r.sequence,
                "label": names[c.label],
                "frames": c.n_frames,
                "log_likelihood": by_name(&c.log_likelihood),
                "per_frame": by_name(&c.per_frame),
                "posterior": by_name(&c.posterior),
            });
            if let Some(t) = r.true_label {
                o["true_label"] = json!(names[t]);
            }
            o
        })
        .collect();
    let mut file = json!({"models": names, "results": res});
    if let Some(c) = confusion {
        file["confusion"] = json!({"labels": names, "counts": c.counts});
        file["accuracy"] = json!(c.accuracy);
    }
    json_bytes(&file)
}

/// The table of `select` as CSV (`docs/format.md`, *select*): one row per grid point.
pub fn selection_csv(
    s: &lfm_kernel::select::Summary,
    results: &[lfm_kernel::select::TaskResult],
) -> Vec<u8> {
    use lfm_kernel::Criterion;
    let folds = s.rows.first().map_or(0, |r| r.per_fold.len());
    let mut header: Vec<String> = vec!["states".into(), "forces".into()];
    match s.criterion {
        Criterion::HeldOut => {
            header.push("heldout_per_frame_mean".into());
            header.push("heldout_per_frame_sd".into());
            header.extend((1..=folds).map(|f| format!("fold_{f}")));
        }
        Criterion::Bic => {
            header.extend(["bic", "log_likelihood", "free_params", "segments"].map(String::from));
        }
    }
    header.extend(["states_used", "converged", "fits", "seconds", "chosen"].map(String::from));
    let rows = s.rows.iter().enumerate().map(|(i, r)| {
        let mut row = vec![r.states.to_string(), r.forces.to_string()];
        match s.criterion {
            Criterion::HeldOut => {
                row.push(num(r.score));
                row.push(r.sd.map_or(String::new(), num));
                row.extend(r.per_fold.iter().map(|v| num(*v)));
            }
            Criterion::Bic => {
                let res = results
                    .iter()
                    .find(|x| (x.task.states, x.task.forces) == (r.states, r.forces));
                row.push(num(r.score));
                row.push(res.map_or(String::new(), |x| num(x.train_log_likelihood)));
                row.push(res.map_or(String::new(), |x| x.n_free_params.to_string()));
                row.push(res.map_or(String::new(), |x| x.n_segments.to_string()));
            }
        }
        row.push(r.states_used.to_string());
        row.push(r.converged.to_string());
        row.push(r.fits.to_string());
        row.push(format!("{:.3}", r.seconds));
        row.push(if i == s.best { "1" } else { "0" }.to_string());
        row
    });
    csv_bytes(&header, rows)
}

/// The table of `select` as JSON: the summary (rows, the chosen point) and every fit's result.
pub fn selection_json(
    plan: &lfm_kernel::Plan,
    s: &lfm_kernel::select::Summary,
    results: &[lfm_kernel::select::TaskResult],
    chosen: &lfm_kernel::select::TaskResult,
) -> Vec<u8> {
    #[derive(Serialize)]
    struct Table<'a> {
        criterion: lfm_kernel::Criterion,
        folds: usize,
        rows: &'a [lfm_kernel::select::Row],
        chosen: Chosen,
        uses_all_states: bool,
        results: &'a [lfm_kernel::select::TaskResult],
        final_fit: &'a lfm_kernel::select::TaskResult,
    }
    #[derive(Serialize)]
    struct Chosen {
        states: usize,
        forces: usize,
    }
    let row = &s.rows[s.best];
    json_bytes(&Table {
        criterion: s.criterion,
        folds: plan.folds,
        rows: &s.rows,
        chosen: Chosen {
            states: row.states,
            forces: row.forces,
        },
        uses_all_states: s.uses_all_states,
        results,
        final_fit: chosen,
    })
}
