//! The options of a fit: every default written once ([`defaults`]), one validation
//! ([`FitOptions::check`]) that the library, the command line and the Python wheel all call,
//! and errors that name the option the way the caller wrote it ([`FitOption::flag`] for the
//! command line, [`FitOption::name`] for Rust and Python).

use std::fmt;

use crate::constraints::{Constraints, PriorChoice};
use crate::emission::{FirstPoint, InitStrategy, MStepOptions};

/// The default of every option. The command line's `--help` and the Python docstrings show
/// these values; nothing else spells them.
pub mod defaults {
    use crate::emission::{FirstPoint, InitStrategy, Precondition};
    use crate::model::Scale;

    /// Number of hidden states `K`.
    pub const N_STATES: usize = 3;
    /// Number of latent forces `Q`.
    pub const N_FORCES: usize = 1;
    /// Segment length `S` (frames, the boundary frame shared with the next segment).
    pub const SEGMENT_LEN: usize = 20;
    /// First and last sample location: `χ = linspace(first, last, S)`.
    pub const TIMES: (f64, f64) = (0.1, 5.1);
    /// First-point mode.
    pub const FIRST_POINT: FirstPoint = FirstPoint::Condition;
    /// Input scaling.
    pub const SCALE: Scale = Scale::MaxAbs;
    /// Restarts.
    pub const N_INIT: usize = 8;
    /// EM iteration limit.
    pub const MAX_ITER: usize = 100;
    /// Relative-improvement tolerance of EM.
    pub const TOL: f64 = 1e-6;
    /// Seed.
    pub const SEED: u64 = 0;
    /// Initialisation strategy.
    pub const INIT: InitStrategy = InitStrategy::Cluster;
    /// Dirichlet pseudo-count of π and A.
    pub const PSEUDO_COUNT: f64 = 0.0;
    /// L-BFGS iterations per state and EM iteration.
    pub const M_STEP_MAX_ITER: u64 = 25;
    /// L-BFGS memory.
    pub const M_STEP_MEMORY: usize = 7;
    /// Each state's L-BFGS continues from its previous M-step's curvature pairs.
    pub const M_STEP_WARM_START: bool = true;
    /// M-steps are preconditioned by the objective's Fisher information in variable-length
    /// fits, plain L-BFGS in fixed-length ones (`MStepOptions::precondition`).
    pub const M_STEP_PRECONDITION: Precondition = Precondition::VariableLength;
    /// When EM converges with a state expecting fewer segments than this share of an even
    /// split (`N/K`), the state is re-seeded (a repair; 0 turns repairs off).
    pub const REPAIR_SHARE: f64 = 0.25;
    /// Repairs per restart, at most.
    pub const MAX_REPAIRS: usize = 10;
    /// Rejected split trials per restart, at most (0 turns them off).
    pub const SPLIT_TRIALS: usize = 1;
    /// Learn each state's distribution of a trajectory's first frame (condition mode).
    pub const LEARN_START: bool = true;
    /// Variable-length fits extrapolate every second EM iteration (SQUAREM).
    pub const ACCELERATE: bool = true;
    /// Variable-length fits run the best [`crate::semi::SCREEN_KEEP`] restarts at their first
    /// evaluation this many EM iterations over segmentations, then only the best goes on.
    pub const SCREEN_ITER: usize = 3;
    /// The ratio of the length classes of variable-length fits' M-step
    /// ([`crate::semi::CLASS_RATIO`]).
    pub const CLASS_RATIO: f64 = crate::semi::CLASS_RATIO;
}

/// An option of a fit or of a model call, for messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum FitOption {
    /// `n_states` / `--states`.
    NStates,
    /// `n_forces` / `--forces`.
    NForces,
    /// `segment_len` / `--segment-len`.
    SegmentLen,
    /// `times` / `--times`.
    Times,
    /// `first_point` / `--first-point`.
    FirstPoint,
    /// `scale` / `--scale`.
    Scale,
    /// `n_init` / `--n-init`.
    NInit,
    /// `max_iter` / `--max-iter`.
    MaxIter,
    /// `tol` / `--tol`.
    Tol,
    /// `pseudo_count` / `--pseudo-count`.
    PseudoCount,
    /// `repair_share` / `--repair-share`.
    RepairShare,
    /// `max_repairs` / `--max-repairs`.
    MaxRepairs,
    /// `split_trials` / `--split-trials`.
    SplitTrials,
    /// `fix` / `--fix` (fixed parameters).
    Fix,
    /// `tie` / `--tie` (tied parameters).
    Tie,
    /// `prior` / `--prior`.
    Prior,
    /// `m_step.max_iter` (library only).
    MStepMaxIter,
    /// `m_step.memory` (library only).
    MStepMemory,
    /// `outputs` (output names).
    Outputs,
    /// `state` (a state index).
    State,
    /// `segments` / `--segments` (how many segments to sample).
    Segments,
    /// `times` of a prediction.
    PredictTimes,
    /// `start` of a prediction.
    Start,
    /// `missing` / `--missing` (outputs treated as unobserved).
    Missing,
    /// `models` / `--model` (the models compared by a classification).
    Models,
    /// `class_prior` / `--class-prior`.
    ClassPrior,
    /// `folds` / `--folds` (cross-validation of a model selection).
    Folds,
    /// `criterion` / `--criterion` (of a model selection).
    Criterion,
    /// `task` (one fit of a model selection).
    Task,
    /// `class_ratio` (library only: the length classes of variable-length fits).
    ClassRatio,
}

impl FitOption {
    /// The name in Rust and Python (`n_states`, `segment_len`, …).
    pub fn name(self) -> &'static str {
        match self {
            Self::NStates => "n_states",
            Self::NForces => "n_forces",
            Self::SegmentLen => "segment_len",
            Self::Times | Self::PredictTimes => "times",
            Self::FirstPoint => "first_point",
            Self::Scale => "scale",
            Self::NInit => "n_init",
            Self::MaxIter => "max_iter",
            Self::Tol => "tol",
            Self::PseudoCount => "pseudo_count",
            Self::RepairShare => "repair_share",
            Self::MaxRepairs => "max_repairs",
            Self::SplitTrials => "split_trials",
            Self::Fix => "fix",
            Self::Tie => "tie",
            Self::Prior => "prior",
            Self::MStepMaxIter => "m_step.max_iter",
            Self::MStepMemory => "m_step.memory",
            Self::Outputs => "outputs",
            Self::State => "state",
            Self::Segments => "segments",
            Self::Start => "start",
            Self::Missing => "missing",
            Self::Models => "models",
            Self::ClassPrior => "class_prior",
            Self::Folds => "folds",
            Self::Criterion => "criterion",
            Self::Task => "task",
            Self::ClassRatio => "class_ratio",
        }
    }

    /// The command-line flag (`--states`, `--segment-len`, …); the library name where the
    /// command line has no flag.
    pub fn flag(self) -> &'static str {
        match self {
            Self::NStates => "--states",
            Self::NForces => "--forces",
            Self::SegmentLen => "--segment-len",
            Self::Times => "--times",
            Self::FirstPoint => "--first-point",
            Self::Scale => "--scale",
            Self::NInit => "--n-init",
            Self::MaxIter => "--max-iter",
            Self::Tol => "--tol",
            Self::PseudoCount => "--pseudo-count",
            Self::RepairShare => "--repair-share",
            Self::MaxRepairs => "--max-repairs",
            Self::SplitTrials => "--split-trials",
            Self::Fix => "--fix",
            Self::Tie => "--tie",
            Self::Prior => "--prior",
            Self::Outputs => "--columns/--joints",
            Self::Segments => "--segments",
            Self::Missing => "--missing",
            Self::Models => "--model",
            Self::ClassPrior => "--class-prior",
            Self::Folds => "--folds",
            Self::Criterion => "--criterion",
            other => other.name(),
        }
    }
}

impl fmt::Display for FitOption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An option out of range: which option, the value given, and what is allowed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OptionError {
    /// The option.
    pub option: FitOption,
    /// The value given, as text.
    pub value: String,
    /// What is allowed (`a whole number >= 1`, `0 <= first < last`, …).
    pub expected: String,
}

impl OptionError {
    /// An error for `option` = `value`, expecting `expected`.
    pub fn new(option: FitOption, value: impl fmt::Display, expected: impl Into<String>) -> Self {
        Self {
            option,
            value: value.to_string(),
            expected: expected.into(),
        }
    }

    /// The message with the option spelled `name` (e.g. a command-line flag).
    pub fn message_with(&self, name: &str) -> String {
        format!("{name} {}: expected {}", self.value, self.expected)
    }
}

impl fmt::Display for OptionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "invalid option {} = {}: expected {}",
            self.option, self.value, self.expected
        )
    }
}

impl std::error::Error for OptionError {}

/// The options of [`HmmLfm::fit`](crate::HmmLfm::fit), built from [`FitOptions::new`] (the
/// [`defaults`]) with one setter per option and validated by [`FitOptions::check`], which the
/// fit calls too. Setters do not validate, so a caller can report every problem with its own
/// spelling of the option ([`OptionError::option`]).
///
/// ```
/// use lfm_kernel::{FitOption, FitOptions, LfmError};
/// let options = FitOptions::new().n_states(4).n_forces(2).seed(7);
/// assert!(options.check().is_ok());
/// let Err(LfmError::InvalidOption(e)) = FitOptions::new().n_forces(0).check() else {
///     panic!("zero forces accepted")
/// };
/// assert_eq!(e.option, FitOption::NForces);
/// assert_eq!(e.to_string(), "invalid option n_forces = 0: expected a whole number >= 1");
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub(crate) n_states: usize,
    pub(crate) n_forces: usize,
    pub(crate) segment_len: usize,
    pub(crate) max_segment_len: Option<usize>,
    pub(crate) times: (f64, f64),
    pub(crate) first_point: FirstPoint,
    pub(crate) scale: crate::model::Scale,
    pub(crate) n_init: usize,
    pub(crate) max_init: Option<usize>,
    pub(crate) max_iter: usize,
    pub(crate) tol: f64,
    pub(crate) seed: u64,
    pub(crate) init: InitStrategy,
    pub(crate) m_step: MStepOptions,
    pub(crate) pseudo_count: f64,
    pub(crate) repair_share: f64,
    pub(crate) max_repairs: usize,
    pub(crate) split_trials: usize,
    pub(crate) learn_start: bool,
    pub(crate) accelerate: bool,
    pub(crate) screen_iter: usize,
    pub(crate) class_ratio: f64,
    pub(crate) constraints: Constraints,
    pub(crate) priors: PriorChoice,
    pub(crate) outputs: Option<Vec<String>>,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            n_states: defaults::N_STATES,
            n_forces: defaults::N_FORCES,
            segment_len: defaults::SEGMENT_LEN,
            max_segment_len: None,
            times: defaults::TIMES,
            first_point: defaults::FIRST_POINT,
            scale: defaults::SCALE,
            n_init: defaults::N_INIT,
            max_init: None,
            max_iter: defaults::MAX_ITER,
            tol: defaults::TOL,
            seed: defaults::SEED,
            init: defaults::INIT,
            m_step: MStepOptions::default(),
            pseudo_count: defaults::PSEUDO_COUNT,
            repair_share: defaults::REPAIR_SHARE,
            max_repairs: defaults::MAX_REPAIRS,
            split_trials: defaults::SPLIT_TRIALS,
            learn_start: defaults::LEARN_START,
            accelerate: defaults::ACCELERATE,
            screen_iter: defaults::SCREEN_ITER,
            class_ratio: defaults::CLASS_RATIO,
            constraints: Constraints::default(),
            priors: PriorChoice::Default,
            outputs: None,
        }
    }
}

macro_rules! option_accessors {
    ($($(#[$doc:meta])* $name:ident : $ty:ty;)*) => {
        $(
            $(#[$doc])*
            #[must_use]
            pub fn $name(mut self, $name: $ty) -> Self {
                self.$name = $name;
                self
            }
        )*
    };
}

impl FitOptions {
    /// The defaults ([`defaults`]).
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    option_accessors! {
        /// Number of hidden states `K` (≥ 1; default [`defaults::N_STATES`]).
        n_states: usize;
        /// Number of latent forces `Q` (≥ 1; default [`defaults::N_FORCES`]).
        n_forces: usize;
        /// First and last sample location, `0 ≤ first < last` (default [`defaults::TIMES`]).
        times: (f64, f64);
        /// First-point mode (default [`defaults::FIRST_POINT`]).
        first_point: FirstPoint;
        /// Input scaling (default [`defaults::SCALE`]).
        scale: crate::model::Scale;
        /// Restarts, the best final objective kept (≥ 1; default [`defaults::N_INIT`]).
        n_init: usize;
        /// EM iteration limit (≥ 0; reaching it is not an error; default
        /// [`defaults::MAX_ITER`]).
        max_iter: usize;
        /// Relative-improvement tolerance of EM (finite, ≥ 0; default [`defaults::TOL`]). A
        /// variable-length fit's fixed-length start uses this or
        /// [`FIXED_START_TOL`](crate::semi::FIXED_START_TOL), whichever is looser.
        tol: f64;
        /// Seed of every random choice (default [`defaults::SEED`]).
        seed: u64;
        /// Initialisation strategy (default [`defaults::INIT`]).
        init: InitStrategy;
        /// M-step optimiser settings (default [`MStepOptions::default`]).
        m_step: MStepOptions;
        /// Dirichlet pseudo-count added to the counts of π and A (finite, ≥ 0; default
        /// [`defaults::PSEUDO_COUNT`]).
        pseudo_count: f64;
        /// Repairs of collapsed states: when EM converges with a state whose expected number
        /// of segments is below `repair_share · N / K`, that state is re-fitted to the
        /// worst-explained half of the largest state's segments and EM goes on
        /// (`hmm::BaumWelch`, *Repairs*; counted in
        /// [`FitReport::repairs`](crate::FitReport::repairs)). In `[0, 1)`, 0 turns repairs
        /// off (default [`defaults::REPAIR_SHARE`]).
        repair_share: f64;
        /// Repairs per restart, at most (default [`defaults::MAX_REPAIRS`]).
        max_repairs: usize;
        /// Split trials: when EM has converged with every state used, the least-used state is
        /// re-seeded from the worst-explained half of the largest state's segments (as in a
        /// repair), EM converges again, and the result is kept only if the objective rose;
        /// at most this many rejected trials per restart, 0 turns them off (default
        /// [`defaults::SPLIT_TRIALS`]; `docs/model.md`, *Split trials*).
        split_trials: usize;
        /// Learn each state's distribution (mean and variance per output) of a trajectory's
        /// first frame, so that the first frame is modelled and sampling starts from it
        /// (`docs/model.md`, *Learned start*; condition mode only; default
        /// [`defaults::LEARN_START`]).
        learn_start: bool;
        /// Accelerated EM in variable-length fits: after every two EM iterations, a SQUAREM
        /// extrapolation along the two steps, kept only when it raises the objective, so EM
        /// stays monotone (`docs/model.md`, *Accelerated EM*; default
        /// [`defaults::ACCELERATE`]). Fixed-length fits do not use it.
        accelerate: bool;
        /// Screening of the restarts of variable-length fits: with more than one restart,
        /// each runs its fixed-length start and one evaluation over segmentations, the
        /// [`SCREEN_KEEP`](crate::semi::SCREEN_KEEP) best there run this many EM iterations,
        /// and only the one with the highest objective then goes on to `max_iter`; the others
        /// end as [`Termination::Screened`](crate::Termination::Screened) (`docs/model.md`,
        /// *Screening of restarts*; default [`defaults::SCREEN_ITER`]). `max_iter` or more
        /// runs every restart to the end. Fixed-length fits do not use it.
        screen_iter: usize;
        /// Length classes of variable-length fits (≥ 1, infinite allowed; default
        /// [`defaults::CLASS_RATIO`]): EM's M-step treats a segment as observed up to the
        /// longest length of its class and unobserved after it, the classes' longest
        /// lengths falling from the longest segment by this ratio
        /// ([`length_classes`](crate::semi::length_classes); `docs/model.md`, *Length
        /// classes*). 1 gives every length its own class (no complete segment padded, the most
        /// work per iteration); infinite pads every segment to the longest (the least work per
        /// iteration, the slowest climb). Segments with missing values are always padded to
        /// the longest. Fixed-length fits do not use it.
        class_ratio: f64;
        /// Fixed and tied parameters, values in the user's units (a sensitivity as for
        /// `input_scale` 1, a noise variance in squared data units; `docs/model.md`,
        /// "Constraints"; default none). The model stores them in model units.
        constraints: Constraints;
        /// The priors of MAP-EM (default [`PriorChoice::Default`], the weak default priors;
        /// [`PriorChoice::None`] for maximum likelihood; given priors are in model units;
        /// `docs/model.md`, "Priors").
        priors: PriorChoice;
    }

    /// Output names (default `y0 … y{D−1}`); their number must be the data's.
    #[must_use]
    pub fn outputs(mut self, outputs: Option<Vec<String>>) -> Self {
        self.outputs = outputs;
        self
    }

    /// Number of states.
    pub fn get_n_states(&self) -> usize {
        self.n_states
    }
    /// Number of latent forces.
    pub fn get_n_forces(&self) -> usize {
        self.n_forces
    }
    /// Segment length (the shortest, with variable-length segments).
    pub fn get_segment_len(&self) -> usize {
        self.segment_len
    }
    /// The longest segment (frames), with variable-length segments
    /// ([`FitOptions::segment_lengths`]); `None` for fixed-length segments.
    pub fn get_max_segment_len(&self) -> Option<usize> {
        self.max_segment_len.filter(|&m| m != self.segment_len)
    }

    /// Segment length `S` in frames (≥ 2; default [`defaults::SEGMENT_LEN`]): fixed-length
    /// segments (it undoes [`FitOptions::segment_lengths`]).
    #[must_use]
    pub fn segment_len(mut self, segment_len: usize) -> Self {
        self.segment_len = segment_len;
        self.max_segment_len = None;
        self
    }

    /// Variable-length segments of `min … max` frames (`docs/model.md`, *Variable-length
    /// segments*); `min == max` is the fixed-length model of that length, exactly. The sample
    /// locations span the longest segment: `max` of them from the first to the last time, and
    /// a `d`-frame segment uses the first `d`.
    #[must_use]
    pub fn segment_lengths(mut self, min: usize, max: usize) -> Self {
        self.segment_len = min;
        self.max_segment_len = Some(max);
        self
    }
    /// First and last sample location.
    pub fn get_times(&self) -> (f64, f64) {
        self.times
    }
    /// First-point mode.
    pub fn get_first_point(&self) -> FirstPoint {
        self.first_point
    }
    /// Input scaling.
    pub fn get_scale(&self) -> crate::model::Scale {
        self.scale
    }
    /// Restarts.
    pub fn get_n_init(&self) -> usize {
        self.n_init
    }

    /// Confirmation restarts: when no other restart reached the best final objective (within
    /// [`CONFIRM_TOL`](crate::CONFIRM_TOL) relative), `n_init` more run, and so on, until one
    /// does or `max_init` have run in all; unset or at most `n_init` (the default): exactly
    /// `n_init` restarts. A landscape with one dominant optimum costs nothing extra; one whose
    /// restarts all end in different optima costs up to `max_init / n_init` times as much
    /// ([`FitReport::best_reached`](crate::FitReport::best_reached) says how many restarts
    /// reached the kept objective). Variable-length fits run `n_init` restarts.
    #[must_use]
    pub fn max_init(mut self, max_init: usize) -> Self {
        self.max_init = Some(max_init);
        self
    }

    /// The most restarts a fit runs ([`FitOptions::max_init`]; `n_init` unless set higher).
    pub fn get_max_init(&self) -> usize {
        self.max_init.unwrap_or(self.n_init).max(self.n_init)
    }
    /// EM iteration limit.
    pub fn get_max_iter(&self) -> usize {
        self.max_iter
    }
    /// Tolerance.
    pub fn get_tol(&self) -> f64 {
        self.tol
    }
    /// Seed.
    pub fn get_seed(&self) -> u64 {
        self.seed
    }
    /// Initialisation strategy.
    pub fn get_init(&self) -> InitStrategy {
        self.init
    }
    /// M-step settings.
    pub fn get_m_step(&self) -> MStepOptions {
        self.m_step
    }
    /// Pseudo-count.
    pub fn get_pseudo_count(&self) -> f64 {
        self.pseudo_count
    }
    /// Repair share.
    pub fn get_repair_share(&self) -> f64 {
        self.repair_share
    }
    /// Repairs per restart, at most.
    pub fn get_max_repairs(&self) -> usize {
        self.max_repairs
    }
    /// Whether the start is learned.
    pub fn get_learn_start(&self) -> bool {
        self.learn_start
    }
    /// Whether variable-length fits are accelerated.
    pub fn get_accelerate(&self) -> bool {
        self.accelerate
    }
    /// The screening iterations of variable-length restarts.
    pub fn get_screen_iter(&self) -> usize {
        self.screen_iter
    }
    /// The ratio of the length classes of variable-length fits.
    pub fn get_class_ratio(&self) -> f64 {
        self.class_ratio
    }
    /// Rejected split trials per restart, at most.
    pub fn get_split_trials(&self) -> usize {
        self.split_trials
    }
    /// Fixed and tied parameters (user units).
    pub fn get_constraints(&self) -> &Constraints {
        &self.constraints
    }
    /// Priors.
    pub fn get_priors(&self) -> &PriorChoice {
        &self.priors
    }
    /// Output names.
    pub fn get_outputs(&self) -> Option<&[String]> {
        self.outputs.as_deref()
    }

    /// The sample locations `χ = linspace(first, last, S)` (`S` the longest segment).
    pub fn sample_locations(&self) -> Vec<f64> {
        let s = self.max_segment_len.unwrap_or(self.segment_len);
        crate::model::linspace(self.times.0, self.times.1, s)
    }

    /// Validates every option; the first one out of range is named in the error.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`](crate::LfmError::InvalidOption).
    pub fn check(&self) -> Result<(), crate::LfmError> {
        let at_least = |option, value: usize, min: usize| {
            if value >= min {
                Ok(())
            } else {
                Err(OptionError::new(
                    option,
                    value,
                    format!("a whole number >= {min}"),
                ))
            }
        };
        let non_negative = |option, value: f64| {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(OptionError::new(option, value, "a finite number >= 0"))
            }
        };
        at_least(FitOption::NStates, self.n_states, 1)?;
        at_least(FitOption::NForces, self.n_forces, 1)?;
        at_least(FitOption::SegmentLen, self.segment_len, 2)?;
        if let Some(max) = self.max_segment_len {
            if max < self.segment_len {
                return Err(OptionError::new(
                    FitOption::SegmentLen,
                    format!("{}:{max}", self.segment_len),
                    "MIN:MAX with 2 <= MIN <= MAX",
                )
                .into());
            }
            if max != self.segment_len && self.first_point != FirstPoint::Condition {
                return Err(OptionError::new(
                    FitOption::FirstPoint,
                    self.first_point,
                    "condition with variable-length segments (a joint-mode density of a \
                     segmentation would count its boundary frames twice)",
                )
                .into());
            }
        }
        let (t0, t1) = self.times;
        if !(t0 >= 0.0 && t1 > t0 && t1.is_finite()) {
            return Err(OptionError::new(
                FitOption::Times,
                format!("{t0}:{t1}"),
                "FIRST:LAST with 0 <= FIRST < LAST, both finite",
            )
            .into());
        }
        if let crate::model::Scale::Value(v) = self.scale
            && !(v > 0.0 && v.is_finite())
        {
            return Err(OptionError::new(
                FitOption::Scale,
                v,
                "max-abs, none or a positive number",
            )
            .into());
        }
        at_least(FitOption::NInit, self.n_init, 1)?;
        non_negative(FitOption::Tol, self.tol)?;
        non_negative(FitOption::PseudoCount, self.pseudo_count)?;
        if self.class_ratio.is_nan() || self.class_ratio < 1.0 {
            return Err(OptionError::new(
                FitOption::ClassRatio,
                self.class_ratio,
                "a number >= 1 (infinite allowed)",
            )
            .into());
        }
        if !(self.repair_share >= 0.0 && self.repair_share < 1.0) {
            return Err(OptionError::new(
                FitOption::RepairShare,
                self.repair_share,
                "a number in [0, 1) (0 turns repairs off)",
            )
            .into());
        }
        if self.m_step.max_iter == 0 {
            return Err(OptionError::new(FitOption::MStepMaxIter, 0, "a whole number >= 1").into());
        }
        at_least(FitOption::MStepMemory, self.m_step.memory, 1)?;
        if let Some(o) = &self.outputs
            && (o.is_empty() || o.iter().any(|n| n.trim().is_empty()))
        {
            return Err(OptionError::new(
                FitOption::Outputs,
                format!("{o:?}"),
                "one non-empty name per output",
            )
            .into());
        }
        Ok(())
    }
}
