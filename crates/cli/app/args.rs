//! The raw command line, as clap derive structs. `super::*::Config::new` turns each into a
//! validated configuration.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use lfm_kernel::constraints::{Fixed, parse_group};
use lfm_kernel::io::SkipFrames;
use lfm_kernel::{FirstPoint, InitStrategy, ParamPath, PriorChoice, Scale, defaults};

const ABOUT: &str = "Learn motor primitives from movement data: hidden Markov models whose \
                     states are latent force models (HMM-LFM)";

const LONG_ABOUT: &str = "\
Learn motor primitives from movement data: hidden Markov models whose states are latent force
models (HMM-LFM).

A trajectory (CSV or CMU Acclaim AMC) is cut into segments of --segment-len frames that share
one frame with the next segment; each segment is emitted by one hidden state, and each state is
a second-order latent force model. `fit` learns a model and writes it as JSON, `segment` gives
the most likely state of every segment (Viterbi), `score` the log-likelihood of every sequence,
`sample` draws new trajectories from a model, `predict` every frame's predictive mean and sd
(optionally with outputs unobserved), `covariance` each state's covariance of one segment,
`classify` the model (class) that explains each sequence best, `select` the numbers of states
and forces by cross-validation, and `plot` draws the figures (SVG or PNG).

Results go to stdout unless -o FILE is given (files are written to a temporary file and renamed,
so a failed command leaves no partial output). Messages, warnings and the progress bar go to
stderr. Exit codes: 0 success, 2 usage or input error, 1 internal failure.";

const EXAMPLES: &str = "\
Examples:
  # Fit the bundled synthetic data, then segment it
  hmmlfm fit examples/synthetic.csv -o model.json
  hmmlfm segment model.json examples/synthetic.csv

  # The thesis' walking experiment from raw CMU AMC files (07.asf beside them)
  hmmlfm fit 07_01.amc 07_02.amc 07_03.amc --joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx \\
      --skip-frames 2,17,0 --forces 3 --scale 102.121 -o walking.json
  hmmlfm score walking.json 07_10.amc 07_11.amc --skip-frames 83,100 --format json

  # Draw 6 sequences of 20 segments from a model (the bundled examples/synthetic.csv)
  hmmlfm sample examples/thesis_synthetic_model.json --segments 20 --sequences 6 --seed 1

  # Choose 2-6 states by 3-fold cross-validation on the bundled walking trials, then draw one
  hmmlfm select examples/cmu07/walking.csv --states 2:6 --folds 3 -o best.json
  hmmlfm plot segmentation best.json examples/cmu07/walking.csv --sequence 07_01 --rate 120 \\
      -o walking.svg";

/// The `hmmlfm` command line.
#[derive(Debug, Parser)]
#[command(
    name = "hmmlfm",
    version,
    about = ABOUT,
    long_about = LONG_ABOUT,
    after_help = EXAMPLES,
    propagate_version = true,
    arg_required_else_help = true
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fit a model to trajectories and write it as JSON.
    #[command(long_about = FIT_ABOUT, after_help = FIT_EXAMPLES)]
    Fit(FitArgs),
    /// Segment trajectories: the most likely state of every segment (Viterbi).
    #[command(long_about = SEGMENT_ABOUT, after_help = SEGMENT_EXAMPLES)]
    Segment(SegmentArgs),
    /// Draw trajectories from a model (CSV that `fit` reads back).
    #[command(long_about = SAMPLE_ABOUT, after_help = SAMPLE_EXAMPLES)]
    Sample(SampleArgs),
    /// Log-likelihood of every sequence under a model.
    #[command(long_about = SCORE_ABOUT, after_help = SCORE_EXAMPLES)]
    Score(ScoreArgs),
    /// Predict every frame and output (mean and sd), optionally with outputs unobserved.
    #[command(long_about = PREDICT_ABOUT, after_help = PREDICT_EXAMPLES)]
    Predict(PredictArgs),
    /// Each state's covariance of one segment (all outputs × sample locations).
    #[command(long_about = COVARIANCE_ABOUT, after_help = COVARIANCE_EXAMPLES)]
    Covariance(CovarianceArgs),
    /// Classify trajectories: which of several models explains each one best.
    #[command(long_about = CLASSIFY_ABOUT, after_help = CLASSIFY_EXAMPLES)]
    Classify(ClassifyArgs),
    /// Choose the numbers of states and forces by cross-validation (or BIC) over a grid.
    #[command(long_about = SELECT_ABOUT, after_help = SELECT_EXAMPLES)]
    Select(SelectArgs),
    /// Draw a figure (SVG or PNG): a segmentation, missing outputs, covariances, a fit.
    #[command(long_about = PLOT_ABOUT, after_help = PLOT_EXAMPLES)]
    Plot(PlotArgs),
    /// Print a shell completion script (bash, zsh, fish, powershell, elvish).
    #[command(long_about = COMPLETIONS_ABOUT, after_help = COMPLETIONS_EXAMPLES)]
    Completions(CompletionsArgs),
    /// Print the manual page (roff), e.g. `hmmlfm man > hmmlfm.1`.
    #[command(long_about = MAN_ABOUT, after_help = MAN_EXAMPLES)]
    Man,
}

const FIT_ABOUT: &str = "\
Fit a model to trajectories and write it as JSON.

Fits an HMM whose states are latent force models by (generalised) EM from --n-init seeded
restarts, keeping the best. The defaults reproduce the thesis: 3 states, segments of 20 frames
observed at 20 sample locations spread over 0.1…5.1. A progress bar (restart, iteration,
log-likelihood, relative improvement, elapsed time) is drawn on stderr when stderr is a
terminal; a summary (states used, log-likelihood, AIC/BIC, time) is printed at the end. The same
--seed gives the same model whatever --threads is.

An empty cell or NaN in a CSV file is a missing value: densities use what is observed and EM its
expected statistics, and the summary counts them (docs/model.md, *Missing values*); segment,
score, predict and plot take them the same way.";

const FIT_EXAMPLES: &str = "\
Examples:
  hmmlfm fit examples/synthetic.csv -o model.json
  hmmlfm fit a.csv b.csv --columns knee,elbow --states 4 --seed 7 -o model.json
  hmmlfm fit 07_01.amc 07_02.amc --joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx \\
      --skip-frames 2,17 --forces 3 --scale 102.121 --threads 2 -o walking.json
  hmmlfm fit log.csv --resample 100 --first-point joint --n-init 16 --max-iter 200 -o m.json";

const SEGMENT_ABOUT: &str = "\
Segment trajectories: the most likely state of every segment (Viterbi).

Writes CSV `sequence,segment,start_frame,end_frame,state` (frames 0-based and inclusive, counted
after --skip-frames), with --posteriors also `p_0 … p_{K-1}`; or, with --format json,
{\"sequences\": [{\"sequence\", \"states\", \"log_probability\", \"start_frames\",
\"posteriors\"}]}, where log_probability is log p(Y, z*) of the Viterbi path in the data's units
(docs/model.md). Outputs default to the model's outputs.";

const SEGMENT_EXAMPLES: &str = "\
Examples:
  hmmlfm segment model.json examples/synthetic.csv
  hmmlfm segment model.json walk.csv --posteriors -o segments.csv
  hmmlfm segment walking.json 07_10.amc --skip-frames 83 --format json --first-point joint";

const PREDICT_ABOUT: &str = "\
Predict every frame and output of trajectories: the predictive mean and standard deviation of an
observation (noise included) after conditioning on the Viterbi path and every observed value.

Writes CSV `sequence,frame,state,` then `<output>_mean,<output>_sd` for each output in model
order, in the data's units; frames are 0-based after --skip-frames, like `segment`, and a frame
shared by two segments has the later segment's state and prediction. With --format json:
{\"outputs\", \"missing\", \"sequences\": [{\"sequence\", \"states\", \"log_probability\",
\"mean\", \"sd\", \"sd_noise_free\"}]}, matrices frames × outputs. Frames after the last whole
segment are not modelled and not written.

Outputs named in --missing are unobserved in every frame: the Viterbi path uses the other outputs
only, and a missing output's value at a segment's start is the previous segment's prediction
(the first segment's comes from the model's learned start, or is 0 for a model without one), so
its sd grows along the trajectory (docs/model.md, *Prediction*). The missing outputs need not
be in the files: without --columns/--joints only the observed ones are read. Missing values (an
empty or NaN cell) are predicted like any other value, from what their segment observes.";

const PREDICT_EXAMPLES: &str = "\
Examples:
  hmmlfm predict model.json examples/synthetic.csv -o predictions.csv
  hmmlfm predict walking.json 07_10.amc --missing rtibia.rx -o knee.json
  hmmlfm predict model.json walk.csv --missing knee,elbow --format json";

const COVARIANCE_ABOUT: &str = "\
Each state's covariance of one segment over all outputs and sample locations, in the data's
squared units: c² K_yy, entries time-major (output d at sample location i is entry i·D + d).

With --conditional, the covariance of the samples after the first given the first ((S−1)·D
entries): what a state's density uses in condition mode. The unconditioned matrix also carries
how far a segment can drift from where it starts, so it is much larger at the end of a segment.
With --correlation, correlations instead of covariances.

Writes CSV `state,row,row_time,row_output,col,col_time,col_output,value` (one row per entry;
times are sample locations), or with --format json {\"outputs\", \"conditional\",
\"correlation\", \"states\": [{\"state\", \"times\", \"outputs\", \"matrix\"}]}.";

const COVARIANCE_EXAMPLES: &str = "\
Examples:
  hmmlfm covariance examples/thesis_synthetic_model.json --state 0 -o k0.csv
  hmmlfm covariance model.json --conditional --correlation -o corr.json";

const CLASSIFY_ABOUT: &str = "\
Classify trajectories with one model per class: the log-likelihood of each sequence under each
model in the data's units, per frame, the posterior over the models p(model | Y) ∝
p(model) p(Y | model), and the label of largest posterior.

The models must score the same values: the same outputs in the same order, segment length,
first-point mode, and all or none with a learned start (fit them with the same flags apart from
the data). Outputs default to the models' outputs.

Writes CSV `sequence,label,frames,` then `log_likelihood_<NAME>`, `per_frame_<NAME>` and
`p_<NAME>` for each model in the order given (with --labels also `true_label`), or with --format
json {\"models\", \"results\": [{\"sequence\", \"label\", \"frames\", \"log_likelihood\": {NAME: …},
\"per_frame\": {NAME: …}, \"posterior\": {NAME: …}}], \"confusion\", \"accuracy\"}. With --labels FILE
(CSV `sequence,label`, sequences named as in the results: the path as given, `#name` for a CSV's
sequences), the confusion matrix (rows: true label, columns: chosen) and the accuracy over the
labelled sequences are printed and written to the JSON.";

const CLASSIFY_EXAMPLES: &str = "\
Examples:
  hmmlfm classify --model walk=walk.json --model run=run.json 35_16.amc 35_28.amc
  hmmlfm classify --model s07=07.json --model s35=35.json trials/*.amc --labels truth.csv \\
      -o classes.json
  hmmlfm classify --model a=a.json --model b=b.json data.csv --class-prior a=0.9,b=0.1";

const SELECT_ABOUT: &str = "\
Choose the numbers of states and forces: fit every point of the grid --states × --forces and
compare the points, then fit the chosen one to all the data and write it (as `fit` would).

With --criterion heldout (the default), K-fold cross-validation over sequences: sequence i (in
the order read, a CSV's sequences in file order) is held out in fold i mod K; each point is
fitted to the other sequences of every fold and scored by the log-likelihood per frame of the
held-out ones, in the data's units; the table gives the mean and sd over the folds. With
--criterion bic, each point is fitted once to all the data and scored by its BIC, k ln(N) − 2
log L with N the training segments (docs/model.md, *Model selection*).

The chosen point has the best score among the points whose every fit used all its states
(Viterbi on its training data); ties go to the smaller point. When no point uses all its
states, the best one is chosen with a warning. Every fit uses the same fitting flags and --seed,
so the result does not depend on --threads; fits run in parallel.

Prints a line per finished fit and the table on stderr (a progress bar on a terminal); --table
FILE writes the table as CSV `states,forces,` then `heldout_per_frame_mean,heldout_per_frame_sd,
fold_1,…` (or `bic,log_likelihood,free_params,segments`) and `states_used,converged,fits,
seconds,chosen`, or as JSON when FILE ends in .json (with every fit's result).";

const SELECT_EXAMPLES: &str = "\
Examples:
  # 2 to 6 states, 1 force, 3 folds of the bundled walking trials
  hmmlfm select examples/cmu07/walking.csv --states 2:6 --folds 3 -o best.json --table grid.csv
  # states and forces, by BIC
  hmmlfm select trials/*.amc --joints ltibia.rx,rtibia.rx --states 2,3,4 --forces 1:3 \\
      --criterion bic -o best.json";

const PLOT_ABOUT: &str = "\
Draw a figure as SVG or PNG (chosen by the -o file name): `segmentation` (each output over
time, the line coloured by the Viterbi state of its segment, segment boundaries, and the
predictive mean ± 2 sd given the path and every observed value), `missing` (outputs predicted
while unobserved, against their true values), `covariance` (each state's covariance of one
segment as a heatmap with a colour bar) and `fit` (a fitted model's log-likelihood per EM
iteration).

Values are in the data's units; times in seconds when the frame rate is known (AMC files, or
--resample, or --rate), else in frames. States use the Okabe–Ito palette (distinguishable with
the common colour-vision deficiencies). Text is drawn with the DejaVu Sans font built into the
binary, so PNGs look the same on every machine.";

const PLOT_EXAMPLES: &str = "\
Examples:
  hmmlfm plot segmentation model.json examples/synthetic.csv -o segmentation.svg
  hmmlfm plot missing walking.json 07_10.amc --joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx \\
      --missing rtibia.rx -o missing.png
  hmmlfm plot covariance walking.json --conditional --correlation -o covariance.svg
  hmmlfm plot fit walking.json -o fit.svg";

const COMPLETIONS_ABOUT: &str = "\
Print a completion script for a shell on stdout: subcommands, flags and their values complete
with Tab once the script is loaded.";

const COMPLETIONS_EXAMPLES: &str = "\
Examples:
  source <(hmmlfm completions bash)                      # this bash session
  hmmlfm completions bash > ~/.local/share/bash-completion/completions/hmmlfm
  hmmlfm completions zsh > \"${fpath[1]}/_hmmlfm\"
  hmmlfm completions fish > ~/.config/fish/completions/hmmlfm.fish";

const MAN_ABOUT: &str = "\
Print the manual page of hmmlfm (roff, section 1) on stdout, generated from the same help as
--help.";

const MAN_EXAMPLES: &str = "\
Examples:
  hmmlfm man > hmmlfm.1 && man -l hmmlfm.1
  hmmlfm man | gzip > ~/.local/share/man/man1/hmmlfm.1.gz";

const SAMPLE_ABOUT: &str = "\
Draw trajectories from a model.

Writes CSV `sequence,frame,state,<outputs>` in the user's units (values multiplied by the
model's input_scale). A sequence of N segments has N·(S−1)+1 frames and starts at 0; `state` is
the ground truth of every frame (a frame shared by two segments carries the later segment's
state). `hmmlfm fit` reads the file back without flags: `sequence`, `frame` and `state` are
reserved columns. Sequence i is drawn with seed `seed·1000003 + i`.";

const SAMPLE_EXAMPLES: &str = "\
Examples:
  hmmlfm sample examples/thesis_synthetic_model.json --segments 20 --sequences 6 --seed 1 \\
      -o examples/synthetic.csv
  hmmlfm sample model.json --segments 50 | head";

const SCORE_ABOUT: &str = "\
Log-likelihood of every sequence under a model.

Writes CSV `sequence,segments,frames,values,log_likelihood,per_frame`, or with --format json
{\"sequences\": [{\"sequence\", \"segments\", \"frames\", \"values\", \"log_likelihood\",
\"per_frame\"}], \"total\": {\"log_likelihood\", \"values\", \"frames\"}}. With --per segment, one
CSV row per segment `sequence,segment,start_frame,end_frame,state,log_likelihood` (the Viterbi
state, and log p(segment | the segments before it), the first segment's including the first
frame under a learned start; they sum to the sequence's figure), or a \"per_segment\" list in
each JSON sequence.

Log-likelihoods are the log density of the data in the units of the files (the model's
input_scale is accounted for), so models fitted with any --scale compare. `values` is the number
of values the density covers; `frames` the frames scored, N(S-1) in condition mode (plus the
first frame with a learned start) and N*S in joint mode (docs/model.md), and `per_frame` =
log_likelihood / frames. The model's first-point
mode is used unless --first-point overrides it. The total is also printed on stderr.";

const SCORE_EXAMPLES: &str = "\
Examples:
  hmmlfm score model.json held_out.csv
  hmmlfm score walking.json 07_10.amc 07_11.amc --skip-frames 83,100 --format json
  hmmlfm score thesis.json 07_10.amc --skip-frames 83 --first-point condition -o scores.csv
  hmmlfm score model.json held_out.csv --per segment -o segments.csv";

/// The flags that read trajectories, the same on every subcommand that reads them.
#[derive(Debug, Args)]
#[command(next_help_heading = "Input")]
pub struct InputArgs {
    /// Output columns of CSV files, comma-separated, e.g. `--columns knee,elbow`.
    ///
    /// Default: every column except the reserved `sequence`, `frame`, `time`, `state` and
    /// `segment` (for `segment`/`score`: the model's outputs). A `sequence` column splits a
    /// file into sequences named FILE#ID; a `time` column must be uniform unless --resample.
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "NAMES",
        allow_negative_numbers = true
    )]
    pub columns: Option<Vec<String>>,
    /// AMC channels, comma-separated: `bone.dof`, or a bone for all its DOFs, e.g.
    /// `--joints ltibia.rx,lfemur`.
    ///
    /// `--joints ltibia.rx,rtibia.rx,lradius.rx,rradius.rx` are the thesis' knees and elbows;
    /// a bone name alone selects all its DOFs (`lfemur` = lfemur.rx,lfemur.ry,lfemur.rz). DOFs come from the ASF
    /// `dof` lines; the root is `root.tx … root.rz`. `fit` on AMC files requires it;
    /// `segment`/`score` default to the model's outputs. Also accepted for CSV (as --columns).
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "JOINTS",
        conflicts_with = "columns"
    )]
    pub joints: Option<Vec<String>>,
    /// The ASF skeleton of the AMC files, e.g. `--asf data/07/07.asf`; repeat it to give one
    /// per AMC file, in their order, e.g. `--asf 07.asf --asf 35.asf` for `07_01.amc 35_01.amc`.
    ///
    /// Default: the single `*.asf` file in each AMC file's folder, or in its parent folder when
    /// there is none beside it (e.g. trials in a `trimmed/` subfolder).
    #[arg(long, value_name = "FILE", allow_negative_numbers = true)]
    pub asf: Vec<PathBuf>,
    /// Leading frames to drop: N for every file, or N1,N2,… one per input file, e.g.
    /// `--skip-frames 2,17,0`.
    ///
    /// The thesis drops a different number per trial (07_01:2, 07_02:17, 07_03:0, …). For
    /// a CSV with a `sequence` column, the file's number applies to each of its sequences.
    /// Frames are counted after skipping everywhere (e.g. segment start_frame).
    #[arg(long, value_name = "N|N1,N2,…", allow_negative_numbers = true)]
    pub skip_frames: Option<SkipFrames>,
    /// Resample onto a uniform grid of HZ frames per second (linear interpolation), e.g.
    /// `--resample 100`.
    ///
    /// Needs a `time` column (CSV) or AMC files (read at
    /// --amc-rate). Without it a `time` column whose steps vary by more than 1e-6 (relative)
    /// is an error.
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub resample: Option<f64>,
    /// Frame rate of AMC files in Hz, used only by --resample (CMU lists its trials at 120),
    /// e.g. `--amc-rate 60`.
    #[arg(
        long,
        value_name = "HZ",
        default_value_t = 120.0,
        allow_negative_numbers = true
    )]
    pub amc_rate: f64,
}

/// `--first-point`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FirstPointArg {
    /// The density of each segment given its first sample (docs/model.md; default).
    Condition,
    /// The joint density of the whole residual (compatibility with the original code).
    Joint,
}

impl From<FirstPoint> for FirstPointArg {
    fn from(f: FirstPoint) -> Self {
        match f {
            FirstPoint::Condition => Self::Condition,
            FirstPoint::Joint => Self::Joint,
        }
    }
}

impl From<FirstPointArg> for FirstPoint {
    fn from(a: FirstPointArg) -> Self {
        match a {
            FirstPointArg::Condition => Self::Condition,
            FirstPointArg::Joint => Self::Joint,
        }
    }
}

/// `--init`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum InitArg {
    /// Cluster the segments (seeded k-means++), then fit each state to its cluster.
    Cluster,
    /// Plausible random parameters for the data.
    Random,
}

impl From<InitStrategy> for InitArg {
    fn from(i: InitStrategy) -> Self {
        match i {
            InitStrategy::Cluster => Self::Cluster,
            InitStrategy::Random => Self::Random,
        }
    }
}

impl From<InitArg> for InitStrategy {
    fn from(a: InitArg) -> Self {
        match a {
            InitArg::Cluster => Self::Cluster,
            InitArg::Random => Self::Random,
        }
    }
}

/// `--format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FormatArg {
    /// Comma-separated values with a header row.
    Csv,
    /// JSON.
    Json,
}

impl From<FormatArg> for crate::output::Format {
    fn from(a: FormatArg) -> Self {
        match a {
            FormatArg::Csv => Self::Csv,
            FormatArg::Json => Self::Json,
        }
    }
}

/// Parses `--scale max-abs|none|VALUE`.
pub fn parse_scale(s: &str) -> Result<Scale, String> {
    match s {
        "max-abs" => Ok(Scale::MaxAbs),
        "none" => Ok(Scale::None),
        v => match v.parse::<f64>() {
            Ok(x) if x > 0.0 && x.is_finite() => Ok(Scale::Value(x)),
            _ => Err(format!(
                "{v:?}: expected max-abs, none or a positive number (e.g. 102.121)"
            )),
        },
    }
}

/// `--segment-len S` (`S:S`) or `MIN:MAX`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SegmentLens(pub usize, pub usize);

impl std::fmt::Display for SegmentLens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0 == self.1 {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{}:{}", self.0, self.1)
        }
    }
}

pub fn parse_segment_lens(s: &str) -> Result<SegmentLens, String> {
    let bad = || format!("{s:?}: expected S or MIN:MAX, whole numbers (e.g. 20 or 10:40)");
    match s.split_once(':') {
        None => s
            .trim()
            .parse()
            .map(|v| SegmentLens(v, v))
            .map_err(|_| bad()),
        Some((a, b)) => Ok(SegmentLens(
            a.trim().parse().map_err(|_| bad())?,
            b.trim().parse().map_err(|_| bad())?,
        )),
    }
}

/// Parses `--times FIRST:LAST`.
/// `--times FIRST:LAST`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Times(pub f64, pub f64);

impl std::fmt::Display for Times {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}", self.0, self.1)
    }
}

pub fn parse_times(s: &str) -> Result<Times, String> {
    let bad = || format!("{s:?}: expected FIRST:LAST with 0 <= FIRST < LAST (e.g. 0.1:5.1)");
    let (a, b) = s.split_once(':').ok_or_else(bad)?;
    let (a, b): (f64, f64) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a >= 0.0 && b > a && b.is_finite() {
        Ok(Times(a, b))
    } else {
        Err(bad())
    }
}

fn whole(s: &str) -> Result<usize, String> {
    s.parse::<usize>()
        .map_err(|_| format!("{s:?}: expected a whole number >= 0"))
}

fn seed(s: &str) -> Result<u64, String> {
    s.parse::<u64>()
        .map_err(|_| format!("{s:?}: expected a whole number from 0 to {}", u64::MAX))
}

fn positive(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("{s:?}: expected a whole number >= 1")),
    }
}

fn positive_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x > 0.0 && x.is_finite() => Ok(x),
        _ => Err(format!("{s:?}: expected a positive number")),
    }
}

fn repair_share(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if (0.0..1.0).contains(&x) => Ok(x),
        _ => Err(format!(
            "{s:?}: expected a number in [0, 1) (0 turns repairs off)"
        )),
    }
}

/// `learned` or `none` of `--start`.
fn parse_start(s: &str) -> Result<bool, String> {
    match s {
        "learned" => Ok(true),
        "none" => Ok(false),
        _ => Err(format!("{s:?}: expected learned or none")),
    }
}

fn non_negative_f64(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(x) if x >= 0.0 && x.is_finite() => Ok(x),
        _ => Err(format!("{s:?}: expected a number >= 0")),
    }
}

/// `hmmlfm fit`.
#[derive(Debug, Args)]
pub struct FitArgs {
    /// Training trajectories: CSV files, or CMU `.amc` files (with --joints).
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Write the model JSON here (default: stdout), e.g. `-o model.json`.
    #[arg(short, long, value_name = "MODEL.json")]
    pub output: Option<PathBuf>,
    #[command(flatten)]
    pub input: InputArgs,
    /// Number of hidden states K, e.g. `--states 4`.
    #[arg(long, value_name = "K", default_value_t = defaults::N_STATES, value_parser = positive, help_heading = "Model", allow_negative_numbers = true)]
    pub states: usize,
    /// Number of latent forces Q per state, e.g. `--forces 3` (the thesis' walking model).
    #[arg(long, value_name = "Q", default_value_t = defaults::N_FORCES, value_parser = positive, help_heading = "Model", allow_negative_numbers = true)]
    pub forces: usize,
    #[command(flatten)]
    pub train: TrainArgs,
}

/// The fitting flags that `fit` and `select` share (everything but the files, the output and
/// the numbers of states and forces).
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Segment length S in frames (consecutive segments share one frame), e.g.
    /// `--segment-len 20`; or MIN:MAX for variable-length segments whose durations each state
    /// learns, e.g. `--segment-len 10:40` (then --times spans the longest segment and a
    /// segment of d frames uses the first d sample locations; docs/model.md, *Variable-length
    /// segments*).
    #[arg(long, value_name = "S|MIN:MAX", default_value_t = SegmentLens(defaults::SEGMENT_LEN, defaults::SEGMENT_LEN), value_parser = parse_segment_lens, help_heading = "Model", allow_negative_numbers = true)]
    pub segment_len: SegmentLens,
    /// First and last sample location of a segment: χ = linspace(FIRST, LAST, S), e.g. `--times 0.1:5.1`.
    #[arg(long, value_name = "FIRST:LAST", default_value_t = Times(defaults::TIMES.0, defaults::TIMES.1), value_parser = parse_times, help_heading = "Model", allow_hyphen_values = true)]
    pub times: Times,
    /// Input scale (model value = raw value / scale): `max-abs` (the largest |value| over the
    /// selected outputs of the training files, after --skip-frames), `none` (1) or a number,
    /// e.g. `--scale 102.121` (the thesis' constant for CMU subject 07).
    #[arg(long, value_name = "max-abs|none|VALUE", default_value_t = defaults::SCALE, value_parser = parse_scale, help_heading = "Model", allow_negative_numbers = true)]
    pub scale: Scale,
    /// How a segment's first sample enters its density, e.g. `--first-point joint`.
    #[arg(long, value_enum, value_name = "MODE", default_value_t = FirstPointArg::from(defaults::FIRST_POINT), help_heading = "Model", allow_negative_numbers = true)]
    pub first_point: FirstPointArg,
    /// EM iteration limit per restart (reaching it is not an error), e.g. `--max-iter 200`.
    #[arg(
        long,
        value_name = "N",
        default_value_t = defaults::MAX_ITER,
        value_parser = whole,
        help_heading = "Fitting",
        allow_negative_numbers = true,
    )]
    pub max_iter: usize,
    /// Stop when the relative improvement of the log-likelihood falls below TOL, e.g. `--tol 1e-8`.
    /// With --segment-len MIN:MAX each restart's fixed-length start on MIN-frame segments
    /// stops at 1e-3, or at TOL if that is looser.
    #[arg(long, value_name = "TOL", default_value_t = defaults::TOL, value_parser = positive_f64, help_heading = "Fitting", allow_negative_numbers = true)]
    pub tol: f64,
    /// Restarts from seeded initialisations; the best is kept, e.g. `--n-init 16`.
    #[arg(long, value_name = "N", default_value_t = defaults::N_INIT, value_parser = positive, help_heading = "Fitting", allow_negative_numbers = true)]
    pub n_init: usize,
    /// At most N restarts in all: while no other restart has reached the best objective, run
    /// --n-init more (the answer then depends far less on --seed; a fit whose restarts agree
    /// costs nothing extra; the summary says how many restarts reached the kept objective).
    /// Default: --n-init (exactly the restarts asked for); variable-length fits ignore it,
    /// e.g. `--max-init 12`.
    #[arg(long, value_name = "N", value_parser = whole, help_heading = "Fitting", allow_negative_numbers = true)]
    pub max_init: Option<usize>,
    /// Variable-length fits (--segment-len MIN:MAX) with several restarts: every restart runs
    /// its fixed-length start and one evaluation over segmentations, the two with the highest
    /// objectives there run N EM iterations, then only the better of them goes on to
    /// convergence (the others end as `screened`); N >= --max-iter runs every restart to the
    /// end (docs/model.md, *Screening of restarts*), e.g. `--screen-iter 20`.
    #[arg(long, value_name = "N", default_value_t = defaults::SCREEN_ITER, value_parser = whole, help_heading = "Fitting", allow_negative_numbers = true)]
    pub screen_iter: usize,
    /// Seed of every random choice, e.g. `--seed 7`.
    #[arg(
        long,
        value_name = "SEED",
        default_value_t = defaults::SEED,
        value_parser = seed,
        help_heading = "Fitting",
        allow_negative_numbers = true,
    )]
    pub seed: u64,
    /// Initialisation strategy of each restart, e.g. `--init random`.
    #[arg(long, value_enum, value_name = "STRATEGY", default_value_t = InitArg::from(defaults::INIT), help_heading = "Fitting", allow_negative_numbers = true)]
    pub init: InitArg,
    /// Dirichlet pseudo-count added to the counts of π and A, e.g. `--pseudo-count 1`.
    #[arg(long, value_name = "C", default_value_t = defaults::PSEUDO_COUNT, value_parser = non_negative_f64, help_heading = "Fitting", allow_negative_numbers = true)]
    pub pseudo_count: f64,
    /// When EM converges with a state expecting fewer segments than this share of an even
    /// split (segments / states), re-seed it and go on, e.g. `--repair-share 0` (no repairs).
    ///
    /// A repaired state is fitted to the worst-explained half of the largest state's segments
    /// and takes half of that state's transitions in; EM goes on from there (docs/model.md,
    /// *Repairs*).
    /// The summary counts the repairs and says when a state stayed unused.
    #[arg(long, value_name = "SHARE", default_value_t = defaults::REPAIR_SHARE, value_parser = repair_share, allow_negative_numbers = true, help_heading = "Fitting")]
    pub repair_share: f64,
    /// Repairs per restart, at most, e.g. `--max-repairs 3`.
    #[arg(long, value_name = "N", default_value_t = defaults::MAX_REPAIRS, value_parser = whole, help_heading = "Fitting", allow_negative_numbers = true)]
    pub max_repairs: usize,
    /// When EM has converged with every state used, re-seed the least-used state from the
    /// worst-explained half of the largest one's segments, converge again, and keep the result
    /// only if the objective rose; at most N rejected trials per restart, e.g.
    /// `--split-trials 0` (none) or `--split-trials 2`.
    #[arg(long, value_name = "N", default_value_t = defaults::SPLIT_TRIALS, value_parser = whole, help_heading = "Fitting", allow_negative_numbers = true)]
    pub split_trials: usize,
    /// Model a trajectory's first frame: `learned` (each state's mean and variance of it are
    /// learned, and samples start from it) or `none` (the first frame is not modelled and
    /// samples start at 0), e.g. `--start none`. Condition mode only (docs/model.md,
    /// *Learned start*).
    #[arg(long, value_name = "learned|none", default_value = "learned", value_parser = parse_start, action = clap::ArgAction::Set, help_heading = "Model", allow_negative_numbers = true)]
    pub start: bool,
    /// Hold parameters at a value while fitting (repeatable), e.g. `--fix sensitivity=1` (the
    /// thesis' synthetic setting) or `--fix 'states[0].noise_var[2]=0.01'`.
    ///
    /// PARAM is `spring`, `damper`, `sensitivity`, `lengthscale` or `noise_var`, optionally
    /// with indices (`spring[0]`, `sensitivity[1][0]`) and a state (`states[2].damper[1]`); a
    /// missing index or `*` means every one. Values are in your units: a noise variance in
    /// squared data units, a sensitivity as at --scale none. Fixed parameters do not count in
    /// the model's AIC and BIC (docs/model.md, *Constraints*).
    #[arg(long, value_name = "PARAM=VALUE", value_parser = str::parse::<Fixed>, allow_hyphen_values = true, help_heading = "Constraints and priors", allow_negative_numbers = true)]
    pub fix: Vec<Fixed>,
    /// Make parameters share one value within each state (repeatable), e.g. `--tie lengthscale`
    /// (one lengthscale for all forces) or `--tie noise_var` (one noise variance for all
    /// outputs).
    ///
    /// A comma-separated list ties the parameters it names, e.g. `--tie 'spring[0],spring[1]'`.
    /// Ties never link two states: each state's M-step is separate.
    #[arg(long, value_name = "PARAM,…", value_parser = parse_group, help_heading = "Constraints and priors", allow_negative_numbers = true)]
    pub tie: Vec<Vec<ParamPath>>,
    /// Priors on the parameters: `default` (weak priors set from the data and --times, which
    /// keep states from explaining an output as white noise) or `none` (maximum likelihood),
    /// e.g. `--prior none` (docs/model.md, *Priors*).
    #[arg(long, value_name = "default|none", default_value = "default", value_parser = str::parse::<PriorChoice>, help_heading = "Constraints and priors", allow_negative_numbers = true)]
    pub prior: PriorChoice,
    /// Worker threads (default: one per core); results do not depend on it, e.g. `--threads 2`.
    #[arg(long, value_name = "N", value_parser = positive, help_heading = "Fitting", allow_negative_numbers = true)]
    pub threads: Option<usize>,
}

/// `hmmlfm segment`.
#[derive(Debug, Args)]
pub struct SegmentArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Trajectories to segment: CSV or `.amc` files.
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Write the segmentation here (default: stdout), e.g. `-o segments.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Also write the posterior state probabilities p_0 … p_{K-1} of every segment, e.g.
    /// `hmmlfm segment model.json walk.csv --posteriors`.
    #[arg(long)]
    pub posteriors: bool,
    /// Output format (default: json when -o ends in .json, else csv), e.g. `--format json`.
    #[arg(long, value_enum, value_name = "FORMAT", allow_negative_numbers = true)]
    pub format: Option<FormatArg>,
    /// Evaluate in this first-point mode instead of the model's, e.g. `--first-point joint`.
    #[arg(long, value_enum, value_name = "MODE", allow_negative_numbers = true)]
    pub first_point: Option<FirstPointArg>,
    /// Worker threads (default: one per core); results do not depend on it, e.g. `--threads 2`.
    #[arg(long, value_name = "N", value_parser = positive, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub input: InputArgs,
}

/// `hmmlfm score`.
#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Trajectories to score: CSV or `.amc` files.
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Write the scores here (default: stdout), e.g. `-o scores.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Output format (default: json when -o ends in .json, else csv), e.g. `--format json`.
    #[arg(long, value_enum, value_name = "FORMAT", allow_negative_numbers = true)]
    pub format: Option<FormatArg>,
    /// Evaluate in this first-point mode instead of the model's, e.g. `--first-point condition`.
    #[arg(long, value_enum, value_name = "MODE", allow_negative_numbers = true)]
    pub first_point: Option<FirstPointArg>,
    /// One row per segment (its Viterbi state and log p(segment | earlier segments)) instead
    /// of one per sequence, e.g. `--per segment`.
    #[arg(long, value_enum, value_name = "UNIT", allow_negative_numbers = true)]
    pub per: Option<PerArg>,
    /// Worker threads (default: one per core); results do not depend on it, e.g. `--threads 2`.
    #[arg(long, value_name = "N", value_parser = positive, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub input: InputArgs,
}

/// `hmmlfm predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Trajectories to predict: CSV or `.amc` files.
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Outputs treated as unobserved in every frame (names from the model, comma-separated),
    /// e.g. `--missing rtibia.rx` or `--missing knee,elbow`.
    #[arg(
        long,
        value_name = "NAME,…",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    pub missing: Vec<String>,
    /// Write the predictions here (default: stdout), e.g. `-o predictions.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Output format (default: json when -o ends in .json, else csv), e.g. `--format json`.
    #[arg(long, value_enum, value_name = "FORMAT", allow_negative_numbers = true)]
    pub format: Option<FormatArg>,
    /// Evaluate in this first-point mode instead of the model's, e.g. `--first-point joint`.
    #[arg(long, value_enum, value_name = "MODE", allow_negative_numbers = true)]
    pub first_point: Option<FirstPointArg>,
    /// Worker threads (default: one per core); results do not depend on it, e.g. `--threads 2`.
    #[arg(long, value_name = "N", value_parser = positive, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub input: InputArgs,
}

/// `hmmlfm covariance`.
#[derive(Debug, Args)]
pub struct CovarianceArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Only this state (0-based; default: every state), e.g. `--state 2`.
    #[arg(long, value_name = "K", allow_negative_numbers = true)]
    pub state: Option<usize>,
    /// The covariance of the samples after the first given the first (what condition mode
    /// uses), e.g. `--conditional`.
    #[arg(long)]
    pub conditional: bool,
    /// Correlations instead of covariances, e.g. `--correlation`.
    #[arg(long)]
    pub correlation: bool,
    /// Write the matrices here (default: stdout), e.g. `-o covariance.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Output format (default: json when -o ends in .json, else csv), e.g. `--format json`.
    #[arg(long, value_enum, value_name = "FORMAT", allow_negative_numbers = true)]
    pub format: Option<FormatArg>,
}

/// `hmmlfm classify`.
#[derive(Debug, Args)]
pub struct ClassifyArgs {
    /// A class and its model (repeatable, at least two make a choice), e.g.
    /// `--model walk=walk.json`.
    #[arg(long = "model", value_name = "NAME=MODEL.json", required = true, value_parser = parse_named_model, allow_negative_numbers = true)]
    pub models: Vec<(String, PathBuf)>,
    /// Trajectories to classify: CSV or `.amc` files.
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Prior probabilities of the classes, every model named once (normalised; default
    /// uniform), e.g. `--class-prior walk=0.7,run=0.3`.
    #[arg(long, value_name = "NAME=P,…", value_delimiter = ',', value_parser = parse_class_prior, allow_negative_numbers = true)]
    pub class_prior: Vec<(String, f64)>,
    /// True labels, CSV `sequence,label`, for the confusion matrix and accuracy, e.g.
    /// `--labels truth.csv`.
    #[arg(long, value_name = "FILE", allow_negative_numbers = true)]
    pub labels: Option<PathBuf>,
    /// Write the classification here (default: stdout), e.g. `-o classes.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Output format (default: json when -o ends in .json, else csv), e.g. `--format json`.
    #[arg(long, value_enum, value_name = "FORMAT", allow_negative_numbers = true)]
    pub format: Option<FormatArg>,
    /// Worker threads (default: one per core); results do not depend on it, e.g. `--threads 2`.
    #[arg(long, value_name = "N", value_parser = positive, allow_negative_numbers = true)]
    pub threads: Option<usize>,
    #[command(flatten)]
    pub input: InputArgs,
}

/// `hmmlfm select`.
#[derive(Debug, Args)]
pub struct SelectArgs {
    /// Trajectories: CSV files, or CMU `.amc` files (with --joints).
    #[arg(required = true, value_name = "FILES")]
    pub files: Vec<PathBuf>,
    /// Write the chosen model's JSON here (default: stdout), e.g. `-o best.json`.
    #[arg(short, long, value_name = "MODEL.json")]
    pub output: Option<PathBuf>,
    /// Write the table here: CSV, or JSON when the name ends in .json, e.g. `--table grid.csv`.
    #[arg(long, value_name = "FILE")]
    pub table: Option<PathBuf>,
    #[command(flatten)]
    pub input: InputArgs,
    /// Numbers of states to try: a range FIRST:LAST, a list or one number, e.g. `--states 2:8`
    /// or `--states 3,5`.
    #[arg(long, value_name = "LIST", default_value = "2:6", value_parser = parse_grid, help_heading = "Selection", allow_negative_numbers = true)]
    pub states: Grid,
    /// Numbers of forces to try, as --states, e.g. `--forces 1:3`.
    #[arg(long, value_name = "LIST", default_value = "1", value_parser = parse_grid, help_heading = "Selection", allow_negative_numbers = true)]
    pub forces: Grid,
    /// Folds of the cross-validation, from 2 to the number of sequences (default: 5, or the
    /// number of sequences when fewer), e.g. `--folds 3`.
    #[arg(long, value_name = "K", value_parser = whole, help_heading = "Selection", allow_negative_numbers = true)]
    pub folds: Option<usize>,
    /// How points are compared: `heldout` (cross-validated log-likelihood per frame) or `bic`,
    /// e.g. `--criterion bic`.
    #[arg(long, value_name = "heldout|bic", default_value = "heldout", value_parser = str::parse::<lfm_kernel::Criterion>, help_heading = "Selection", allow_negative_numbers = true)]
    pub criterion: lfm_kernel::Criterion,
    #[command(flatten)]
    pub train: TrainArgs,
}

/// `hmmlfm plot`.
#[derive(Debug, Args)]
pub struct PlotArgs {
    /// What to draw.
    #[command(subcommand)]
    pub kind: PlotKind,
}

/// The figures of `hmmlfm plot`.
#[derive(Debug, Subcommand)]
pub enum PlotKind {
    /// Each output over time coloured by Viterbi state, with the predictive mean ± 2 sd.
    #[command(
        after_help = "Example:\n  hmmlfm plot segmentation model.json examples/synthetic.csv -o segmentation.svg"
    )]
    Segmentation(PlotDataArgs),
    /// Outputs predicted while unobserved (--missing), against their true values.
    #[command(
        after_help = "Example:\n  hmmlfm plot missing model.json examples/synthetic.csv --missing y3 -o missing.png"
    )]
    Missing(PlotDataArgs),
    /// Each state's covariance of one segment as a heatmap.
    #[command(
        after_help = "Example:\n  hmmlfm plot covariance model.json --conditional --correlation -o covariance.svg"
    )]
    Covariance(PlotCovarianceArgs),
    /// A fitted model's log-likelihood per EM iteration.
    #[command(after_help = "Example:\n  hmmlfm plot fit model.json -o fit.svg")]
    Fit(PlotFitArgs),
}

/// The figure file and its size.
#[derive(Debug, Args)]
pub struct FigureArgs {
    /// The figure: a name ending in .svg or .png, e.g. `-o segmentation.svg`.
    #[arg(short, long, value_name = "FILE.svg|FILE.png", required = true)]
    pub output: PathBuf,
    /// Width in pixels, e.g. `--width 1400`.
    #[arg(long, value_name = "PX", default_value_t = 1000, value_parser = positive, allow_negative_numbers = true)]
    pub width: usize,
    /// Height in pixels (default: fitted to the panels), e.g. `--height 600`.
    #[arg(long, value_name = "PX", value_parser = positive, allow_negative_numbers = true)]
    pub height: Option<usize>,
}

/// `hmmlfm plot segmentation|missing`.
#[derive(Debug, Args)]
pub struct PlotDataArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// The trajectory file: CSV or `.amc`.
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Which sequence of a CSV file with several: its `sequence` value or `FILE#ID` name
    /// (default: the first), e.g. `--sequence 07_03`.
    #[arg(long, value_name = "NAME", allow_negative_numbers = true)]
    pub sequence: Option<String>,
    /// Outputs treated as unobserved (for `missing`, required; comma-separated), e.g.
    /// `--missing rtibia.rx`.
    #[arg(
        long,
        value_name = "NAME,…",
        value_delimiter = ',',
        allow_negative_numbers = true
    )]
    pub missing: Vec<String>,
    /// Frames per second for the time axis (default: the AMC rate, or --resample's), e.g.
    /// `--rate 120`.
    #[arg(long, value_name = "HZ", value_parser = positive_f64, allow_negative_numbers = true)]
    pub rate: Option<f64>,
    #[command(flatten)]
    pub figure: FigureArgs,
    #[command(flatten)]
    pub input: InputArgs,
}

/// `hmmlfm plot covariance`.
#[derive(Debug, Args)]
pub struct PlotCovarianceArgs {
    /// The model JSON (written by `hmmlfm fit`).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Only this state (0-based; default: every state), e.g. `--state 1`.
    #[arg(long, value_name = "K", value_parser = whole, allow_negative_numbers = true)]
    pub state: Option<usize>,
    /// The covariance of the samples after the first, given the first (condition mode's), e.g.
    /// `--conditional`.
    #[arg(long)]
    pub conditional: bool,
    /// Correlations instead of covariances, e.g. `--correlation`.
    #[arg(long)]
    pub correlation: bool,
    #[command(flatten)]
    pub figure: FigureArgs,
}

/// `hmmlfm plot fit`.
#[derive(Debug, Args)]
pub struct PlotFitArgs {
    /// The model JSON (written by `hmmlfm fit`, with its fit record).
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    #[command(flatten)]
    pub figure: FigureArgs,
}

/// A list of counts (`--states`, `--forces` of `select`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grid(pub Vec<usize>);

/// `FIRST:LAST` (inclusive), `A,B,…` or one number, every value ≥ 1.
pub fn parse_grid(s: &str) -> Result<Grid, String> {
    let one = |v: &str| -> Result<usize, String> {
        match v.trim().parse::<usize>() {
            Ok(n) if n >= 1 => Ok(n),
            _ => Err(format!(
                "{s:?}: expected whole numbers >= 1 as FIRST:LAST, A,B,… or one number, e.g. 2:6"
            )),
        }
    };
    let max = lfm_kernel::select::MAX_GRID_VALUE;
    let v = if let Some((a, b)) = s.split_once(':') {
        let (a, b) = (one(a)?, one(b)?);
        if a > b {
            return Err(format!(
                "{s:?}: the range is empty (FIRST must not exceed LAST), e.g. {b}:{a}"
            ));
        }
        if b > max {
            return Err(format!("{s:?}: at most {max}"));
        }
        (a..=b).collect()
    } else {
        s.split(',').map(one).collect::<Result<Vec<_>, _>>()?
    };
    if let Some(x) = v.iter().find(|&&x| x > max) {
        return Err(format!("{s:?}: {x} is more than {max}"));
    }
    Ok(Grid(v))
}

/// `hmmlfm completions`.
#[derive(Debug, Args)]
pub struct CompletionsArgs {
    /// The shell, e.g. `hmmlfm completions bash`.
    #[arg(value_enum, value_name = "SHELL")]
    pub shell: clap_complete::Shell,
}

/// `NAME=PATH` of `--model`.
fn parse_named_model(s: &str) -> Result<(String, PathBuf), String> {
    match s.split_once('=') {
        Some((name, path)) if !name.trim().is_empty() && !path.is_empty() => {
            Ok((name.trim().to_string(), PathBuf::from(path)))
        }
        _ => Err(format!(
            "{s:?}: expected NAME=MODEL.json, e.g. walk=walk.json"
        )),
    }
}

/// `NAME=P` of `--class-prior`.
fn parse_class_prior(s: &str) -> Result<(String, f64), String> {
    let bad = || format!("{s:?}: expected NAME=P with P a positive number, e.g. walk=0.7");
    let (name, p) = s.split_once('=').ok_or_else(bad)?;
    match p.trim().parse::<f64>() {
        Ok(p) if p > 0.0 && p.is_finite() && !name.trim().is_empty() => {
            Ok((name.trim().to_string(), p))
        }
        _ => Err(bad()),
    }
}

/// What one row of `score` is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PerArg {
    /// One row per sequence (the default).
    Sequence,
    /// One row per segment.
    Segment,
}

/// `hmmlfm sample`.
#[derive(Debug, Args)]
pub struct SampleArgs {
    /// The model JSON.
    #[arg(value_name = "MODEL.json")]
    pub model: PathBuf,
    /// Segments per sequence N (each sequence has N·(S−1)+1 frames), e.g. `--segments 20`.
    #[arg(long, value_name = "N", value_parser = positive, allow_negative_numbers = true)]
    pub segments: usize,
    /// Number of sequences, e.g. `--sequences 4`.
    #[arg(long, value_name = "M", default_value_t = 1, value_parser = positive, allow_negative_numbers = true)]
    pub sequences: usize,
    /// Seed (sequence i uses seed·1000003 + i), e.g. `--seed 1`.
    #[arg(
        long,
        value_name = "SEED",
        default_value_t = 0,
        value_parser = seed,
        allow_negative_numbers = true
    )]
    pub seed: u64,
    /// Write the samples here (default: stdout), e.g. `-o synthetic.csv`.
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    #[test]
    fn the_command_line_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn fit_defaults_are_the_library_defaults() {
        let cli = Cli::try_parse_from(["hmmlfm", "fit", "x.csv"]).unwrap();
        let Command::Fit(a) = cli.command else {
            panic!("fit")
        };
        let d = lfm_kernel::FitOptions::new();
        assert_eq!(a.states, d.get_n_states());
        assert_eq!(a.forces, d.get_n_forces());
        assert_eq!(
            a.train.segment_len,
            SegmentLens(d.get_segment_len(), d.get_segment_len())
        );
        assert_eq!((a.train.times.0, a.train.times.1), d.get_times());
        assert_eq!(a.train.scale, d.get_scale());
        assert_eq!(FirstPoint::from(a.train.first_point), d.get_first_point());
        assert_eq!(a.train.max_iter, d.get_max_iter());
        assert_eq!(a.train.tol, d.get_tol());
        assert_eq!(a.train.n_init, d.get_n_init());
        assert_eq!(a.train.max_init, None);
        assert_eq!(a.train.screen_iter, d.get_screen_iter());
        assert_eq!(a.train.seed, d.get_seed());
        assert_eq!(InitStrategy::from(a.train.init), d.get_init());
        assert_eq!(a.train.pseudo_count, d.get_pseudo_count());
        assert_eq!(a.train.repair_share, d.get_repair_share());
        assert_eq!(a.train.max_repairs, d.get_max_repairs());
        assert_eq!(a.train.split_trials, d.get_split_trials());
        assert_eq!(a.train.start, d.get_learn_start());
    }

    #[test]
    fn every_flag_and_argument_has_help_with_an_example() {
        let cli = Cli::command();
        let mut subs: Vec<&clap::Command> = cli.get_subcommands().collect();
        // nested subcommands too (`plot segmentation`, …)
        let nested: Vec<&clap::Command> = subs.iter().flat_map(|s| s.get_subcommands()).collect();
        subs.extend(nested);
        for sub in subs {
            assert!(
                sub.get_after_help().is_some(),
                "{}: no examples",
                sub.get_name()
            );
            for arg in sub.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" || id == "version" {
                    continue;
                }
                let help = format!(
                    "{} {}",
                    arg.get_help().map(ToString::to_string).unwrap_or_default(),
                    arg.get_long_help()
                        .map(ToString::to_string)
                        .unwrap_or_default()
                );
                assert!(help.trim().len() > 10, "{} {id}: no help", sub.get_name());
                if arg.get_long().is_some() {
                    assert!(
                        help.to_lowercase().contains("e.g."),
                        "{} --{id}: no example",
                        sub.get_name()
                    );
                }
            }
        }
    }

    #[test]
    fn grids_parse() {
        assert_eq!(parse_grid("2:5"), Ok(Grid(vec![2, 3, 4, 5])));
        assert_eq!(parse_grid("3"), Ok(Grid(vec![3])));
        assert_eq!(parse_grid("4, 2,9"), Ok(Grid(vec![4, 2, 9])));
        assert_eq!(parse_grid("3:3"), Ok(Grid(vec![3])));
        assert!(
            parse_grid("5:2")
                .unwrap_err()
                .contains("the range is empty")
        );
        for bad in ["0", "2:0", "a", "", "2,,3", "-1", "1.5", "2:"] {
            assert!(parse_grid(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn scale_and_times_parse() {
        assert_eq!(parse_scale("max-abs"), Ok(Scale::MaxAbs));
        assert_eq!(parse_scale("none"), Ok(Scale::None));
        assert_eq!(parse_scale("102.121"), Ok(Scale::Value(102.121)));
        assert!(parse_scale("-1").is_err());
        assert_eq!(parse_times("0.1:5.1"), Ok(Times(0.1, 5.1)));
        assert!(parse_times("5:1").is_err());
        assert!(parse_times("1").is_err());
    }
}
