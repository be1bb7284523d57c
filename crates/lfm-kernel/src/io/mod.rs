//! Reading trajectories: CSV ([`csv`]) and CMU Acclaim AMC with its ASF skeleton
//! ([`acclaim`]), then the steps every subcommand shares (`docs/format.md`): leading frames dropped
//! per file (`--skip-frames`), a `time` column checked for uniform steps or resampled
//! (`--resample HZ`), and every file checked to give the same outputs.
//!
//! Order of the steps, per sequence: parse → drop the leading frames → resample (if asked).
//! A sequence is named `FILE` (the path as given) or `FILE#ID` for the values of a CSV
//! `sequence` column.

pub mod acclaim;
pub mod csv;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::{HmmLfm, Trajectory};

mod error;
mod write;

pub use error::{ReadError, ReadErrorKind};
pub use write::write_atomic;

/// The largest relative spread `(max step − min step) / mean step` of a `time` column that
/// counts as uniform.
pub const UNIFORM_TOLERANCE: f64 = 1e-6;

/// One sequence as parsed from a file, before the shared steps.
#[derive(Debug, Clone, PartialEq)]
pub struct RawSequence {
    /// The value of the CSV `sequence` column, if the file has one.
    pub id: Option<String>,
    /// Output names (`D`).
    pub outputs: Vec<String>,
    /// Values, frame-major (`T × D`).
    pub values: Vec<f64>,
    /// The `time` column, if any (`T` values).
    pub times: Option<Vec<f64>>,
    /// The line of the file where each frame starts (`T` values; for messages).
    pub frame_lines: Vec<u64>,
}

impl RawSequence {
    /// Number of frames.
    pub fn n_frames(&self) -> usize {
        self.frame_lines.len()
    }
}

/// How many leading frames to drop (`--skip-frames`).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum SkipFrames {
    /// Keep every frame.
    #[default]
    None,
    /// The same number for every file.
    All(usize),
    /// One number per input file, in order.
    PerFile(Vec<usize>),
}

impl SkipFrames {
    /// The number for input file `index` of `n_files`.
    ///
    /// # Errors
    /// A per-file list whose length is not `n_files` (a usage error).
    pub fn for_file(&self, index: usize, n_files: usize) -> Result<usize, ReadError> {
        match self {
            Self::None => Ok(0),
            Self::All(n) => Ok(*n),
            Self::PerFile(v) if v.len() == n_files => Ok(v[index]),
            Self::PerFile(v) => Err(ReadError::usage(format!(
                "--skip-frames lists {} numbers for {n_files} input files; give one number \
                 for every file or one per file",
                v.len()
            ))),
        }
    }
}

impl FromStr for SkipFrames {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let v = s
            .split(',')
            .map(|t| {
                t.trim().parse::<usize>().map_err(|_| {
                    format!("{t:?} is not a frame count; expected N or N1,N2,… (e.g. 2,17,0)")
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(if v.len() == 1 {
            Self::All(v[0])
        } else {
            Self::PerFile(v)
        })
    }
}

/// The input-reading settings shared by every subcommand that reads trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadOptions {
    /// Outputs to read (`--columns`/`--joints`): CSV column names, or AMC channels
    /// `bone.dof` / bone names (all its DOFs). `None`: every non-reserved CSV column, every
    /// AMC channel.
    pub selection: Option<Vec<String>>,
    /// The ASF skeletons of the AMC files (`--asf`, repeatable): none — the single `*.asf`
    /// beside each `.amc`, or in its parent folder when there is none beside it
    /// ([`find_asf`]); one — every AMC file's; one per AMC file — in the order of the AMC
    /// files among the inputs.
    pub asf: Vec<PathBuf>,
    /// Leading frames to drop.
    pub skip_frames: SkipFrames,
    /// Resample onto a uniform grid of this rate (Hz) by linear interpolation.
    pub resample: Option<f64>,
    /// The frame rate of AMC files (Hz), used only with `resample`.
    pub amc_rate: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            selection: None,
            asf: Vec::new(),
            skip_frames: SkipFrames::None,
            resample: None,
            amc_rate: 120.0,
        }
    }
}

/// A sequence ready for the model.
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    /// `FILE` or `FILE#ID`.
    pub name: String,
    /// The file it came from.
    pub file: PathBuf,
    /// The frames (user units), after skipping and resampling.
    pub trajectory: Trajectory,
    /// Leading frames dropped.
    pub skipped: usize,
    /// Frames in the file (before skipping and resampling).
    pub file_frames: usize,
    /// The rate it was resampled at (Hz), if it was.
    pub resampled: Option<f64>,
}

/// Everything read from the input files.
#[derive(Debug, Clone, PartialEq)]
pub struct Inputs {
    /// Output names, the same for every sequence.
    pub outputs: Vec<String>,
    /// The sequences, in input order.
    pub sequences: Vec<Sequence>,
    /// Every file read, ASF skeletons included.
    pub files_read: Vec<PathBuf>,
    /// Warnings for the user (an incomplete last AMC frame that was dropped, …).
    pub warnings: Vec<String>,
}

/// The kind of a trajectory file, from its extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// CMU Acclaim motion (`.amc`).
    Amc,
    /// Anything else is read as CSV.
    Csv,
}

impl FileKind {
    /// `.amc` (any case) is AMC, everything else CSV.
    pub fn of(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("amc") => Self::Amc,
            _ => Self::Csv,
        }
    }
}

/// Checks that `times` are uniformly spaced (relative spread of the steps at most
/// [`UNIFORM_TOLERANCE`]).
///
/// # Errors
/// Names the file, the line where the first irregular step ends and the spread, and suggests
/// `--resample HZ`.
pub fn check_uniform(file: &str, times: &[f64], lines: &[u64]) -> Result<(), ReadError> {
    if times.len() < 3 {
        return Ok(());
    }
    let steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    let (lo, hi) = steps
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &s| {
            (a.min(s), b.max(s))
        });
    let mean = (times[times.len() - 1] - times[0]) / steps.len() as f64;
    let spread = (hi - lo) / mean;
    if spread <= UNIFORM_TOLERANCE {
        return Ok(());
    }
    let first = steps
        .iter()
        .position(|s| ((s - steps[0]) / mean).abs() > UNIFORM_TOLERANCE)
        .unwrap_or(0)
        + 1;
    Err(ReadError::at_line(
        file,
        lines.get(first).copied().unwrap_or(0),
        format!(
            "the time column is not uniform: time steps range from {lo} to {hi} (relative \
             spread {spread:.3e} > {UNIFORM_TOLERANCE:e}; this step is {}); pass --resample HZ \
             to interpolate onto a uniform grid",
            steps[first - 1]
        ),
    ))
}

/// The most values (frames × outputs) a resampled sequence may have (400 MB of `f64`).
pub const MAX_RESAMPLED_VALUES: usize = 50_000_000;

/// Linear interpolation of `values` (`T × D`, at increasing `times`) onto `t_0 + k / hz` for
/// every `k ≥ 0` up to the last time. A value between two samples is missing (`NaN`) when
/// either of them is.
///
/// # Errors
/// A message when the grid would hold more than [`MAX_RESAMPLED_VALUES`] values.
pub fn resample(values: &[f64], d: usize, times: &[f64], hz: f64) -> Result<Vec<f64>, String> {
    let (Some(&t0), Some(&t1)) = (times.first(), times.last()) else {
        return Ok(Vec::new());
    };
    let steps = ((t1 - t0) * hz * (1.0 + 1e-12) + 1e-9).floor();
    if !(steps >= 0.0 && (steps + 1.0) * (d.max(1) as f64) <= MAX_RESAMPLED_VALUES as f64) {
        return Err(format!(
            "resampling {} s at {hz} Hz would give {} frames of {d} outputs, more than \
             {MAX_RESAMPLED_VALUES} values; check the time column and HZ",
            t1 - t0,
            steps + 1.0
        ));
    }
    let n = steps as usize + 1;
    let mut out = Vec::with_capacity(n * d);
    let last = times.len() - 1;
    let mut j = 0;
    for k in 0..n {
        let t = (t0 + k as f64 / hz).min(t1);
        while j + 1 < last && times[j + 1] < t {
            j += 1;
        }
        let jb = (j + 1).min(last);
        let (ta, tb) = (times[j], times[jb]);
        let w = if tb > ta {
            ((t - ta) / (tb - ta)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        for o in 0..d {
            let (a, b) = (values[j * d + o], values[jb * d + o]);
            // a missing neighbour makes the value missing, unless it has no weight
            out.push(if w == 0.0 {
                a
            } else if w == 1.0 {
                b
            } else {
                a + w * (b - a)
            });
        }
    }
    Ok(out)
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, ReadError> {
    std::fs::read(path).map_err(|e| ReadError::io(path, "read it", &e))
}

/// `; did you mean "X"?` for the candidate most like `name` (Jaro–Winkler similarity of the
/// lowercase names at least 0.8), or nothing.
pub(crate) fn did_you_mean<'a>(
    name: &str,
    candidates: impl IntoIterator<Item = &'a str>,
) -> String {
    let lower = name.to_lowercase();
    candidates
        .into_iter()
        .map(|c| (strsim::jaro_winkler(&lower, &c.to_lowercase()), c))
        .filter(|(score, c)| *score >= 0.8 && *c != name)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| format!("; did you mean {c:?}?"))
        .unwrap_or_default()
}

/// The ASF of an AMC file: `explicit`, or the single `*.asf` in the AMC's folder, or, when
/// that folder has none, the single `*.asf` in its parent (trials kept in a `trimmed/` or
/// similar subfolder of the subject's folder).
///
/// # Errors
/// No `*.asf` in either folder (the message names both and points at `--asf`), or several in
/// the first folder that has any (the message lists them).
pub fn find_asf(amc: &Path, explicit: Option<&Path>) -> Result<PathBuf, ReadError> {
    if let Some(p) = explicit {
        return Ok(p.to_path_buf());
    }
    let dir = match amc.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let parent = match dir.canonicalize() {
        Ok(d) => d.parent().map(Path::to_path_buf),
        Err(_) => None,
    };
    let mut looked = Vec::new();
    for (i, folder) in std::iter::once(dir).chain(parent).enumerate() {
        let entries = match std::fs::read_dir(&folder) {
            Ok(entries) => entries,
            Err(e) if i == 0 => return Err(ReadError::io(&folder, "list it", &e)),
            // a parent folder that cannot be listed just has no skeleton to offer
            Err(e) => {
                looked.push(format!("{} (cannot list it: {e})", folder.display()));
                continue;
            }
        };
        let mut found: Vec<PathBuf> = entries
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("asf"))
                    && p.is_file()
            })
            .collect();
        found.sort();
        match found.len() {
            0 => looked.push(folder.display().to_string()),
            1 => return Ok(found.remove(0)),
            _ => {
                return Err(ReadError::in_file(
                    &amc.display().to_string(),
                    format!(
                        "several ASF skeletons in {} ({}); choose one with --asf FILE",
                        folder.display(),
                        found
                            .iter()
                            .map(|p| p.display().to_string())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
    }
    Err(ReadError::in_file(
        &amc.display().to_string(),
        format!(
            "no ASF skeleton (*.asf) in {}; pass one with --asf FILE",
            looked.join(" or in its parent ")
        ),
    ))
}

/// Reads one AMC file with its skeleton, selecting `selection` (all channels without one).
///
/// # Errors
/// As [`acclaim::Skeleton::parse`], [`acclaim::parse_amc`] and
/// [`acclaim::Skeleton::resolve`].
pub fn amc_sequence(
    amc_name: &str,
    amc: &[u8],
    asf_name: &str,
    skeleton: &acclaim::Skeleton,
    selection: Option<&[String]>,
) -> Result<(RawSequence, Vec<String>), ReadError> {
    let motion = acclaim::parse_amc(amc_name, amc, skeleton)?;
    let (idx, outputs) = match selection {
        Some(sel) => skeleton.resolve(asf_name, sel)?,
        None => ((0..skeleton.n_channels()).collect(), skeleton.channels()),
    };
    let nc = motion.n_channels;
    let values = motion
        .values
        .chunks(nc)
        .flat_map(|frame| idx.iter().map(move |&i| frame[i]))
        .collect();
    Ok((
        RawSequence {
            id: None,
            outputs,
            values,
            times: None,
            frame_lines: motion.frame_lines,
        },
        motion.warnings,
    ))
}

/// Reads every input file with the shared steps (`docs/format.md`).
///
/// # Errors
/// Any reader error, a `--skip-frames` list of the wrong length or that drops every frame, a
/// non-uniform `time` column without `--resample`, and files that give different outputs.
pub fn read_inputs<P: AsRef<Path>>(paths: &[P], opts: &ReadOptions) -> Result<Inputs, ReadError> {
    if paths.is_empty() {
        return Err(ReadError::usage("no input files"));
    }
    if let Some(hz) = opts.resample
        && !(hz > 0.0 && hz.is_finite())
    {
        return Err(ReadError::usage(format!(
            "--resample {hz}: expected a positive rate in Hz"
        )));
    }
    let n_amc = paths
        .iter()
        .filter(|p| FileKind::of(p.as_ref()) == FileKind::Amc)
        .count();
    if opts.asf.len() > 1 && opts.asf.len() != n_amc {
        return Err(ReadError::usage(format!(
            "--asf is given {} times for {} AMC file{}: give one skeleton for every AMC file, or \
             one per AMC file in their order",
            opts.asf.len(),
            n_amc,
            if n_amc == 1 { "" } else { "s" }
        )));
    }
    let mut amc_index = 0;
    let mut inputs = Inputs {
        outputs: Vec::new(),
        sequences: Vec::new(),
        files_read: Vec::new(),
        warnings: Vec::new(),
    };
    let mut skeletons: HashMap<PathBuf, acclaim::Skeleton> = HashMap::new();
    let mut first_file = String::new();
    for (fi, path) in paths.iter().enumerate() {
        let path = path.as_ref();
        let skip = opts.skip_frames.for_file(fi, paths.len())?;
        let name = path.display().to_string();
        let raw = match FileKind::of(path) {
            FileKind::Csv => {
                if path
                    .extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("asf"))
                {
                    return Err(ReadError::usage(format!(
                        "{name} is an ASF skeleton, not a trajectory; pass it with --asf and \
                         give the .amc files"
                    )));
                }
                let bytes = read_bytes(path)?;
                csv::parse_csv(&name, &bytes, opts.selection.as_deref())?
            }
            FileKind::Amc => {
                let explicit = match opts.asf.len() {
                    0 => None,
                    1 => Some(opts.asf[0].as_path()),
                    _ => Some(opts.asf[amc_index].as_path()),
                };
                amc_index += 1;
                let asf = find_asf(path, explicit)?;
                if !skeletons.contains_key(&asf) {
                    let bytes = read_bytes(&asf)?;
                    let skel = acclaim::Skeleton::parse(&asf.display().to_string(), &bytes)?;
                    inputs.files_read.push(asf.clone());
                    skeletons.insert(asf.clone(), skel);
                }
                let bytes = read_bytes(path)?;
                let (mut raw, warnings) = amc_sequence(
                    &name,
                    &bytes,
                    &asf.display().to_string(),
                    &skeletons[&asf],
                    opts.selection.as_deref(),
                )?;
                inputs.warnings.extend(warnings);
                if opts.resample.is_some() {
                    raw.times = Some(
                        (0..raw.n_frames())
                            .map(|i| i as f64 / opts.amc_rate)
                            .collect(),
                    );
                }
                vec![raw]
            }
        };
        inputs.files_read.push(path.to_path_buf());
        for mut r in raw {
            let seq_name = match &r.id {
                Some(id) => format!("{name}#{id}"),
                None => name.clone(),
            };
            if inputs.sequences.is_empty() {
                inputs.outputs = r.outputs.clone();
                first_file = name.clone();
            } else if r.outputs != inputs.outputs {
                return Err(ReadError::in_file(
                    &name,
                    format!(
                        "its outputs ({}) differ from those of {first_file} ({}); select the \
                         same outputs with --columns/--joints",
                        r.outputs.join(", "),
                        inputs.outputs.join(", ")
                    ),
                ));
            }
            let d = r.outputs.len();
            let file_frames = r.n_frames();
            if skip >= file_frames {
                return Err(ReadError::in_file(
                    &seq_name,
                    format!("--skip-frames {skip} drops all of its {file_frames} frames"),
                ));
            }
            r.values.drain(..skip * d);
            r.frame_lines.drain(..skip);
            if let Some(t) = r.times.as_mut() {
                t.drain(..skip);
            }
            let values = match (&r.times, opts.resample) {
                (Some(t), Some(hz)) => {
                    resample(&r.values, d, t, hz).map_err(|e| ReadError::in_file(&seq_name, e))?
                }
                (None, Some(_)) => {
                    return Err(ReadError::usage(format!(
                        "{name}: --resample needs a `time` column (or AMC files, read at \
                         --amc-rate)"
                    )));
                }
                (Some(t), None) => {
                    check_uniform(&seq_name, t, &r.frame_lines)?;
                    std::mem::take(&mut r.values)
                }
                (None, None) => std::mem::take(&mut r.values),
            };
            let trajectory =
                Trajectory::new(d, values).map_err(|e| ReadError::from_lfm(&seq_name, &e))?;
            inputs.sequences.push(Sequence {
                name: seq_name,
                file: path.to_path_buf(),
                trajectory,
                skipped: skip,
                file_frames,
                resampled: opts.resample,
            });
        }
    }
    Ok(inputs)
}

/// Parses a model held in memory; `file` names it in messages.
///
/// # Errors
/// Not UTF-8, not JSON, or invalid (`FILE: invalid model: states[1].spring[0]: …`).
pub fn parse_model(file: &str, bytes: &[u8]) -> Result<HmmLfm, ReadError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| ReadError::in_file(file, "not a model JSON: the file is not UTF-8 text"))?;
    HmmLfm::from_json(text).map_err(|e| ReadError::from_lfm(file, &e))
}

/// Reads a model file.
///
/// # Errors
/// An unreadable file, or as [`parse_model`].
pub fn read_model(path: &Path) -> Result<HmmLfm, ReadError> {
    parse_model(&path.display().to_string(), &read_bytes(path)?)
}

/// Writes a model's JSON (with a final newline) to `path` atomically ([`write_atomic`]).
///
/// # Errors
/// As [`write_atomic`].
pub fn save_model(model: &HmmLfm, path: &Path) -> Result<(), ReadError> {
    write_atomic(path, model_json(model).as_bytes())
}

/// The model as JSON text with a final newline.
pub fn model_json(model: &HmmLfm) -> String {
    let mut s = model.to_json();
    s.push('\n');
    s
}

/// Reads one trajectory file (CSV, or AMC with its ASF found as [`ReadOptions::asf`] says)
/// with the default steps: every sequence of the file, all outputs (or `selection`).
///
/// # Errors
/// As [`read_inputs`].
pub fn read_trajectories(path: &Path, opts: &ReadOptions) -> Result<Inputs, ReadError> {
    read_inputs(&[path], opts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn skip_frames_parse() {
        assert_eq!("3".parse::<SkipFrames>().unwrap(), SkipFrames::All(3));
        assert_eq!(
            "2, 17,0".parse::<SkipFrames>().unwrap(),
            SkipFrames::PerFile(vec![2, 17, 0])
        );
        assert!("2,x".parse::<SkipFrames>().is_err());
        assert!(SkipFrames::PerFile(vec![1, 2]).for_file(0, 3).is_err());
    }

    #[test]
    fn uniform_times_pass_and_irregular_ones_are_named() {
        let t: Vec<f64> = (0..10).map(|i| i as f64 * 0.1).collect();
        let lines: Vec<u64> = (2..12).collect();
        check_uniform("f", &t, &lines).unwrap();
        let mut bad = t.clone();
        bad[5] += 0.01;
        let e = check_uniform("f", &bad, &lines).unwrap_err();
        assert!(
            e.message()
                .starts_with("f:7: the time column is not uniform"),
            "{e}"
        );
        assert!(e.message().contains("--resample"));
    }

    #[test]
    fn resampling_interpolates_linearly() {
        let t = [0.0, 0.1, 0.3, 0.4];
        let v = [0.0, 10.0, 1.0, 11.0, 3.0, 13.0, 4.0, 14.0];
        let r = resample(&v, 2, &t, 10.0).unwrap();
        assert_eq!(r.len(), 10);
        for (k, pair) in r.chunks(2).enumerate() {
            assert!((pair[0] - k as f64).abs() < 1e-12);
            assert!((pair[1] - (10.0 + k as f64)).abs() < 1e-12);
        }
        assert!(resample(&v[..4], 2, &[0.0, 1e300], 10.0).is_err());
        // found by cargo-fuzz: a time column spanning 71 million seconds at 7 Hz
        assert!(resample(&v[..4], 2, &[0.0, 71_224_910.2], 7.0).is_err());
        assert_eq!(resample(&v[..2], 2, &[3.0], 10.0).unwrap(), [0.0, 10.0]);
        // a missing sample makes the values between it and its neighbours missing, not the
        // values on the samples next to it
        let nan = f64::NAN;
        let v = [0.0, 1.0, nan, 2.0, 4.0];
        let r = resample(&v, 1, &[0.0, 0.2, 0.4, 0.6, 0.8], 10.0).unwrap();
        let missing: Vec<bool> = r.iter().map(|x| x.is_nan()).collect();
        assert_eq!(
            missing,
            [false, false, false, true, true, true, false, false, false]
        );
        assert_eq!((r[2], r[6], r[8]), (1.0, 2.0, 4.0));
    }
}
