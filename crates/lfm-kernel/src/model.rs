//! The HMM-LFM model: fit, segment, posteriors, score, sample, predict, and its JSON form
//! (`docs/format.md`). The command line and the Python wheel are thin layers over [`HmmLfm`].
//!
//! Every log-likelihood here is in the user's units: the log density of the data as given,
//! `log p_model(Y / c) − n ln c` with `c` the input scale and `n` the values the density
//! covers ([`ScoreDetails::n_values`]; `docs/model.md`, "Units and log-likelihoods").

use hmm::{BaumWelchParams, FitControl, FitWarning, Hmm, Pairwise, RowMatrix, Termination};
use serde::{Deserialize, Serialize};

use crate::constraints::{Constraints, Prior, PriorChoice, resolve_priors};
use crate::emission::{FirstPoint, LfmEmission, LfmInit, LfmState};
use crate::error::KernelError;
use crate::lfm_error::LfmError;
use crate::options::{FitOption, FitOptions, OptionError};
use crate::params::{LfmParams, NoiseVar};
use crate::semi::{Durations, SemiFitOptions, SemiLfm};
use crate::trajectory::Trajectory;

/// The format tag and version of the model JSON.
pub const MODEL_FORMAT: &str = "hmmlfm-model";
/// The model JSON version this crate writes (it reads versions 1 and 2).
pub const MODEL_VERSION: u32 = 2;

/// How raw values are scaled into model units (`model = raw / input_scale`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scale {
    /// The largest `|value|` over the training trajectories (default).
    MaxAbs,
    /// No scaling (`input_scale = 1`).
    None,
    /// A given positive scale.
    Value(f64),
}

impl std::fmt::Display for Scale {
    /// `max-abs`, `none` or the value (the command line's spelling).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Scale::MaxAbs => f.write_str("max-abs"),
            Scale::None => f.write_str("none"),
            Scale::Value(v) => write!(f, "{v}"),
        }
    }
}

/// `linspace(first, last, n)`.
pub fn linspace(first: f64, last: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![first];
    }
    (0..n)
        .map(|i| first + (last - first) * i as f64 / (n - 1) as f64)
        .collect()
}

/// What a fit reports, as stored in the model JSON's `fit` field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitInfo {
    /// Final total log-likelihood (in [`FitInfo::units`]).
    pub log_likelihood: f64,
    /// Values the density covers (version 2; `None` in version-1 files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_values: Option<usize>,
    /// Missing values in the training data (written only when there were any).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub n_missing: usize,
    /// EM iterations of the kept restart.
    pub iterations: usize,
    /// How the fit ended.
    #[serde(with = "termination_serde")]
    pub termination: Termination,
    /// Log-likelihood after every iteration (the first entry is the starting model).
    pub history: Vec<f64>,
    /// The seed of the fit.
    pub seed: u64,
    /// Akaike information criterion.
    pub aic: f64,
    /// Bayesian information criterion.
    pub bic: f64,
    /// `data` (the user's units; every version-2 file) or `model` (a version-1 file, whose
    /// figures are in model units).
    #[serde(default = "units_model")]
    pub units: String,
}

#[allow(clippy::trivially_copy_pass_by_ref)] // serde's signature
fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl FitInfo {
    /// The record of a fit's report (user units) and seed.
    fn of_report(report: &FitReport, seed: u64) -> Self {
        Self {
            log_likelihood: report.log_likelihood,
            n_values: Some(report.n_values),
            n_missing: report.n_missing,
            iterations: report.iterations,
            termination: report.termination,
            history: report.history.clone(),
            seed,
            aic: report.aic,
            bic: report.bic,
            units: "data".into(),
        }
    }
}

fn units_model() -> String {
    "model".into()
}

pub(crate) mod termination_serde {
    use hmm::Termination;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(t: &Termination, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(t.name())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Termination, D::Error> {
        let text = String::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

/// Progress of a fit, passed to the observer after every evaluation of the objective.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct FitProgress {
    /// Restart index (0-based).
    pub restart: usize,
    /// M-steps done so far in this restart (0 for the starting model).
    pub iteration: usize,
    /// Log-likelihood of the current model (user units).
    pub log_likelihood: f64,
    /// Log-likelihood plus log prior (user units).
    pub objective: f64,
    /// Relative improvement of the objective EM tests against `tol` (computed in model
    /// units, as the engine does); `None` at iteration 0 and in a variable-length fit.
    pub relative_improvement: Option<f64>,
    /// What the fit is doing.
    pub stage: FitStage,
}

/// What a fit is doing when it reports [`FitProgress`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FitStage {
    /// EM of the model asked for.
    Em,
    /// The fixed-length fit on the shortest segments that each restart of a variable-length
    /// fit begins from ([`FitOptions::segment_lengths`]); its log-likelihood and objective
    /// are that fixed-length model's, of the data cut into shortest segments.
    FixedStart,
}

/// One restart of a fit.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct RestartReport {
    /// How it ended.
    pub termination: Termination,
    /// M-steps done.
    pub iterations: usize,
    /// Final objective (user units).
    pub objective: f64,
    /// Expected number of segments of every state under the restart's final model.
    pub state_weights: Vec<f64>,
    /// Its repairs of collapsed states and accepted split trials, in order.
    pub repairs: Vec<hmm::Repair>,
    /// Split trials it tried and rejected.
    pub rejected_splits: usize,
    /// Accepted extrapolations of accelerated EM (variable-length fits,
    /// [`FitOptions::accelerate`]; 0 otherwise).
    pub extrapolations: usize,
    /// Share of training segments whose Viterbi state equals the kept restart's, after the
    /// best relabelling of the states (1 for the kept restart; `hmm::agreement`).
    pub agreement: f64,
}

/// The report of [`HmmLfm::fit`] (of the kept restart, except [`FitReport::restarts`]).
/// Log-likelihoods are in the user's units.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct FitReport {
    /// How the fit ended.
    pub termination: Termination,
    /// M-steps done.
    pub iterations: usize,
    /// Log-likelihood of the returned model on the training data.
    pub log_likelihood: f64,
    /// Log prior of the returned model (0 without pseudo-count).
    pub log_prior: f64,
    /// Log-likelihood after each M-step (entry 0: the starting model).
    pub history: Vec<f64>,
    /// Objective (log-likelihood + log prior) after each M-step.
    pub objective_history: Vec<f64>,
    /// Warnings of the kept restart, in the order they arose.
    pub warnings: Vec<FitWarning>,
    /// Repairs of collapsed states in the kept restart ([`FitOptions::repair_share`]), in
    /// order (objectives in user units); `history` is non-decreasing between them.
    pub repairs: Vec<hmm::Repair>,
    /// Index of the kept restart.
    pub restart: usize,
    /// Every restart, in order.
    pub restarts: Vec<RestartReport>,
    /// How many restarts reached the kept one's objective (within [`crate::CONFIRM_TOL`]
    /// relative, in the engine's units); 1: no other did, so another seed may well give
    /// another answer ([`FitOptions::max_init`]).
    pub best_reached: usize,
    /// Free parameters of the model.
    pub n_free_params: usize,
    /// Segments of the training data (the observations of AIC/BIC).
    pub n_segments: usize,
    /// Values the density covers.
    pub n_values: usize,
    /// Missing values in the training data (`NaN`; `docs/model.md`, *Missing values*).
    pub n_missing: usize,
    /// Akaike information criterion, `2k − 2 log L`.
    pub aic: f64,
    /// Bayesian information criterion, `k ln(segments) − 2 log L`.
    pub bic: f64,
}

/// The log-likelihood of one trajectory with what it covers.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct ScoreDetails {
    /// `log p(Y)` in the user's units.
    pub log_likelihood: f64,
    /// Segments scored.
    pub n_segments: usize,
    /// Frames scored: `N(S−1)` in condition mode, `N·S` in joint mode.
    pub n_frames: usize,
    /// Values the density covers: frames scored × outputs, less the missing values (and, for
    /// an output whose first value in a segment is missing with nothing observed before it,
    /// its first observed value there, from which the others are measured).
    pub n_values: usize,
    /// `log p(y_n | y_<n)` of every segment (user units); they sum to `log_likelihood`.
    pub per_segment: Vec<f64>,
}

impl ScoreDetails {
    /// `log_likelihood / n_frames`.
    pub fn per_frame(&self) -> f64 {
        self.log_likelihood / self.n_frames as f64
    }
}

/// The Viterbi segmentation of one trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Segmentation {
    /// One state per segment.
    pub states: Vec<usize>,
    /// `log p(Y, z*)` of the path.
    pub log_probability: f64,
    /// First frame of every segment (0-based).
    pub start_frames: Vec<usize>,
    /// Last frame of every segment (0-based, inclusive: the next segment's first).
    pub end_frames: Vec<usize>,
}

/// An HMM whose states are latent force models, with its output names and input scale.
#[derive(Debug, Clone)]
pub struct HmmLfm {
    outputs: Vec<String>,
    input_scale: f64,
    hmm: Hmm<LfmEmission>,
    fit: Option<FitInfo>,
    /// The Dirichlet pseudo-count of π and A the model was fitted with.
    pseudo_count: f64,
    /// Per-state segment durations (variable-length segments), or `None` (fixed length).
    durations: Option<Durations>,
}

/// Values one segment's density covers: `(S−1)·D` in condition mode, `S·D` in joint mode.
fn values_per_segment(first_point: FirstPoint, s: usize, d: usize) -> usize {
    match first_point {
        FirstPoint::Condition => (s - 1) * d,
        FirstPoint::Joint => s * d,
    }
}

pub(crate) fn check_trajectories(trajs: &[Trajectory], d: usize, s: usize) -> Result<(), LfmError> {
    for (index, t) in trajs.iter().enumerate() {
        if t.n_outputs() != d {
            return Err(KernelError::ShapeMismatch {
                name: "trajectory outputs",
                expected: d,
                found: t.n_outputs(),
            }
            .into());
        }
        if t.n_segments(s) == 0 {
            return Err(LfmError::TooShort {
                index,
                frames: t.n_frames(),
                segment_len: s,
            });
        }
    }
    Ok(())
}

impl HmmLfm {
    /// Fits a model to trajectories given in the user's units, reporting every EM iteration to
    /// `observer` (nothing is printed). The observer returns `()` to go on, or a
    /// [`FitControl`] value (`ControlFlow::Break(())`, `false`) to stop: the fit then ends
    /// cleanly with [`Termination::Stopped`] and the best model evaluated so far.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] for options out of range ([`FitOptions::check`]),
    /// [`KernelError::Empty`] without trajectories, [`LfmError::TooShort`] for a trajectory
    /// shorter than one segment, [`LfmError::NeverObserved`] for an output whose every value
    /// is missing, [`LfmError::ConstantData`], and engine errors
    /// ([`LfmError::Hmm`]). Reaching `max_iter` is not an error.
    pub fn fit<F, C>(
        trajectories: &[Trajectory],
        options: &FitOptions,
        mut observer: F,
    ) -> Result<(Self, FitReport), LfmError>
    where
        F: FnMut(&FitProgress) -> C,
        C: FitControl,
    {
        options.check()?;
        let first = trajectories.first().ok_or(KernelError::Empty {
            name: "trajectories",
        })?;
        let d = first.n_outputs();
        let s = options.segment_len;
        check_trajectories(trajectories, d, s)?;
        let outputs = match &options.outputs {
            Some(o) if o.len() == d => o.clone(),
            Some(o) => {
                return Err(OptionError::new(
                    FitOption::Outputs,
                    o.join(","),
                    format!("{d} names, one per output of the data"),
                )
                .into());
            }
            None => (0..d).map(|i| format!("y{i}")).collect(),
        };
        if let Some(o) = (0..d).find(|&o| {
            trajectories
                .iter()
                .all(|t| (0..t.n_frames()).all(|f| t.frame(f)[o].is_nan()))
        }) {
            return Err(LfmError::NeverObserved {
                output: outputs[o].clone(),
            });
        }
        let input_scale = match options.scale {
            Scale::None => 1.0,
            Scale::Value(v) => v,
            Scale::MaxAbs => {
                let m = trajectories
                    .iter()
                    .flat_map(|t| t.as_slice())
                    .fold(0.0_f64, |m, v| m.max(v.abs()));
                if m > 0.0 {
                    m
                } else {
                    return Err(LfmError::ConstantData);
                }
            }
        };
        let scaled: Vec<Trajectory> = trajectories
            .iter()
            .map(|t| t.scaled(1.0 / input_scale))
            .collect();
        // constraints and priors checked against the model's shape before any work, the
        // constraints in the user's units (as given), then converted
        options
            .constraints
            .resolve(options.n_states, d, options.n_forces)
            .map_err(|e| LfmError::spec("constraint", e))?;
        if let PriorChoice::Given(p) = &options.priors {
            resolve_priors(p, options.n_states, d, options.n_forces)
                .map_err(|e| LfmError::spec("prior", e))?;
        }
        let init = LfmInit {
            n_forces: options.n_forces,
            sample_locations: options.sample_locations(),
            first_point: options.first_point,
            strategy: options.init,
            // (its preconditioning is resolved where the fit's kind is known: a fixed-length
            // emission takes `VariableLength` as `Never`, the variable-length fit resolves it)
            m_step: options.m_step,
            constraints: options.constraints.to_model_units(input_scale),
            priors: options.priors.clone(),
            learn_start: options.learn_start,
            sensitivity_units: None,
        };
        if let Some(max) = options.get_max_segment_len() {
            return Self::fit_variable(
                trajectories,
                &scaled,
                options,
                init,
                max,
                outputs,
                input_scale,
                &mut observer,
            );
        }
        let fitter = BaumWelchParams::new()
            .max_iter(options.max_iter)
            .tol(options.tol)
            .n_init(options.n_init)
            .max_init(options.get_max_init())
            .seed(options.seed)
            .pseudo_count(options.pseudo_count)
            .repair_share(options.repair_share)
            .max_repairs(options.max_repairs)
            .split_trials(options.split_trials)
            .build()?;
        let n_segments: usize = trajectories.iter().map(|t| t.n_segments(s)).sum();
        let learns_start = options.learn_start && options.first_point == FirstPoint::Condition;
        let n_values: usize = trajectories
            .iter()
            .map(|t| {
                crate::emission::segment_values(t, s, options.first_point, learns_start)
                    .iter()
                    .sum::<usize>()
            })
            .sum();
        let n_missing: usize = trajectories.iter().map(Trajectory::n_missing).sum();
        let shift = -(n_values as f64) * input_scale.ln();
        let (hmm, report) = fitter.fit_from_data::<LfmEmission, _, _, _>(
            &init,
            options.n_states,
            &scaled,
            |p| {
                let stop = observer(&FitProgress {
                    restart: p.restart,
                    iteration: p.iteration,
                    log_likelihood: p.log_likelihood + shift,
                    objective: p.objective + shift,
                    relative_improvement: p.relative_improvement,
                    stage: FitStage::Em,
                });
                if stop.stop() {
                    std::ops::ControlFlow::Break(())
                } else {
                    std::ops::ControlFlow::Continue(())
                }
            },
        )?;
        // the M-steps' memory belongs to this fit, not to the model
        let (pi, a, emission) = hmm.into_parts();
        let hmm = Hmm::new(pi, a, emission.without_m_step_memory())?;
        let model = Self {
            outputs,
            input_scale,
            hmm,
            fit: None,
            pseudo_count: options.pseudo_count,
            durations: None,
        };
        let log_likelihood = report.log_likelihood + shift;
        let k = report.n_free_params as f64;
        let in_user_units = |repairs: &[hmm::Repair]| -> Vec<hmm::Repair> {
            repairs
                .iter()
                .map(|r| {
                    let mut r = r.clone();
                    r.objective_before += shift;
                    r.objective_after += shift;
                    r
                })
                .collect()
        };
        let report = FitReport {
            termination: report.termination,
            iterations: report.iterations,
            log_likelihood,
            log_prior: report.log_prior,
            history: report.history.iter().map(|v| v + shift).collect(),
            objective_history: report.objective_history.iter().map(|v| v + shift).collect(),
            warnings: report.warnings,
            repairs: in_user_units(&report.repairs),
            restart: report.restart,
            restarts: report
                .restarts
                .iter()
                .map(|r| RestartReport {
                    termination: r.termination,
                    iterations: r.iterations,
                    objective: r.objective + shift,
                    state_weights: r.state_weights.clone(),
                    repairs: in_user_units(&r.repairs),
                    rejected_splits: r.rejected_splits,
                    extrapolations: 0,
                    agreement: r.agreement,
                })
                .collect(),
            best_reached: report.best_reached,
            n_free_params: report.n_free_params,
            n_segments,
            n_values,
            n_missing,
            aic: 2.0 * k - 2.0 * log_likelihood,
            bic: k * (n_segments as f64).ln() - 2.0 * log_likelihood,
        };
        let fit = FitInfo::of_report(&report, options.seed);
        Ok((
            Self {
                fit: Some(fit),
                ..model
            },
            report,
        ))
    }

    /// [`HmmLfm::fit`] with variable-length segments (`docs/model.md`, *Variable-length
    /// segments*).
    #[allow(clippy::too_many_arguments)]
    fn fit_variable<F, C>(
        trajectories: &[Trajectory],
        scaled: &[Trajectory],
        options: &FitOptions,
        init: LfmInit,
        max: usize,
        outputs: Vec<String>,
        input_scale: f64,
        observer: &mut F,
    ) -> Result<(Self, FitReport), LfmError>
    where
        F: FnMut(&FitProgress) -> C,
        C: FitControl,
    {
        let min = options.segment_len;
        let semi_options = SemiFitOptions {
            n_states: options.n_states,
            min,
            max,
            init,
            n_init: options.n_init,
            max_iter: options.max_iter,
            screen_iter: options.screen_iter,
            screen_keep: crate::semi::SCREEN_KEEP,
            tol: options.tol,
            seed: options.seed,
            duration_pseudo_count: crate::semi::DURATION_PSEUDO_COUNT,
            pseudo_count: options.pseudo_count,
            fixed_start: Some(crate::semi::FixedStart {
                tol: options.tol.max(crate::semi::FIXED_START_TOL),
                repair_share: options.repair_share,
                max_repairs: options.max_repairs,
                split_trials: options.split_trials,
            }),
            accelerate: options.accelerate,
            class_ratio: options.class_ratio,
        };
        let learns_start = options.learn_start;
        let ln_c = input_scale.ln();
        // the values of the data: every observed value after the first frame up to the last
        // frame a segmentation can end on (every duration has a positive probability), and
        // the first frame's with a start
        let mut shift = 0.0;
        let mut n_values = 0usize;
        for t in trajectories {
            let end = crate::semi::last_reachable_frame(t.n_frames(), min, max);
            let v = crate::semi::value_count(t, end, learns_start);
            n_values += v;
            shift -= v as f64 * ln_c;
        }
        // the fixed-length start's values: its segments' values, in the data's units
        let first_point = semi_options.init.first_point;
        let start_shift = -(trajectories
            .iter()
            .map(|t| {
                crate::emission::segment_values(
                    t,
                    min,
                    first_point,
                    learns_start && first_point == FirstPoint::Condition,
                )
                .iter()
                .sum::<usize>()
            })
            .sum::<usize>() as f64)
            * ln_c;
        let (semi, rep) = SemiLfm::fit(scaled, &semi_options, &mut |p| {
            let (stage, shift) = match p.stage {
                crate::semi::SemiStage::FixedStart => (FitStage::FixedStart, start_shift),
                crate::semi::SemiStage::Em => (FitStage::Em, shift),
            };
            observer(&FitProgress {
                restart: p.restart,
                iteration: p.iteration,
                log_likelihood: p.log_likelihood + shift,
                objective: p.objective + shift,
                relative_improvement: None,
                stage,
            })
            .stop()
        })?;
        let emission = semi.emission.without_m_step_memory();
        let model = Self::from_parts(
            outputs,
            input_scale,
            semi.initial.clone(),
            &semi.transition,
            emission,
        )?
        .with_durations(semi.durations.clone())?;
        // the exact figures of the returned model (a segmentation may end before the last
        // frame when the durations cannot reach it)
        let mut log_likelihood = 0.0;
        let mut n_values_exact = 0usize;
        let mut n_segments = 0usize;
        for t in trajectories {
            let sc = model.score_details(t)?;
            log_likelihood += sc.log_likelihood;
            n_values_exact += sc.n_values;
            n_segments += sc.n_segments;
        }
        debug_assert!(n_values_exact <= n_values);
        let termination = if rep.stopped {
            Termination::Stopped
        } else if rep.converged {
            Termination::Converged
        } else {
            Termination::MaxIterations
        };
        let w = max - min + 1;
        let k_states = options.n_states;
        let n_free = model.hmm.n_free_params() + k_states * (w - 1);
        let k = n_free as f64;
        let report = FitReport {
            termination,
            iterations: rep.iterations,
            log_likelihood,
            log_prior: rep.objective.last().copied().unwrap_or(0.0)
                - rep.history.last().copied().unwrap_or(0.0),
            history: rep.history.iter().map(|v| v + shift).collect(),
            objective_history: rep.objective.iter().map(|v| v + shift).collect(),
            warnings: rep.warnings.clone(),
            repairs: Vec::new(),
            restart: rep.restart,
            restarts: rep
                .restarts
                .iter()
                .map(|r| RestartReport {
                    termination: if r.stopped {
                        Termination::Stopped
                    } else if r.converged {
                        Termination::Converged
                    } else if r.screened {
                        Termination::Screened
                    } else {
                        Termination::MaxIterations
                    },
                    iterations: r.iterations,
                    objective: r.objective + shift,
                    state_weights: r.state_weights.clone(),
                    repairs: Vec::new(),
                    rejected_splits: 0,
                    extrapolations: r.extrapolations,
                    agreement: f64::NAN,
                })
                .collect(),
            best_reached: hmm::reaching_best(
                &rep.restarts.iter().map(|r| r.objective).collect::<Vec<_>>(),
            ),
            n_free_params: n_free,
            n_segments,
            n_values: n_values_exact,
            n_missing: trajectories.iter().map(Trajectory::n_missing).sum(),
            aic: 2.0 * k - 2.0 * log_likelihood,
            bic: k * (n_segments.max(1) as f64).ln() - 2.0 * log_likelihood,
        };
        let fit = FitInfo::of_report(&report, options.seed);
        Ok((
            Self {
                fit: Some(fit),
                pseudo_count: options.pseudo_count,
                ..model
            },
            report,
        ))
    }

    /// Builds a model from its parts (values in model units).
    ///
    /// # Errors
    /// Invalid probabilities or shapes ([`LfmError::Hmm`], [`KernelError::ShapeMismatch`]).
    pub fn from_parts(
        outputs: Vec<String>,
        input_scale: f64,
        initial_probs: Vec<f64>,
        transition: &[Vec<f64>],
        emission: LfmEmission,
    ) -> Result<Self, LfmError> {
        if outputs.len() != emission.n_outputs() {
            return Err(KernelError::ShapeMismatch {
                name: "outputs",
                expected: emission.n_outputs(),
                found: outputs.len(),
            }
            .into());
        }
        if !(input_scale > 0.0 && input_scale.is_finite()) {
            return Err(LfmError::InvalidModel {
                field: "input_scale".into(),
                reason: format!("{input_scale}; expected a positive number"),
            });
        }
        let a = RowMatrix::from_rows(transition)?;
        let hmm = Hmm::new(initial_probs, a, emission)?;
        Ok(Self {
            outputs,
            input_scale,
            hmm,
            fit: None,
            pseudo_count: 0.0,
            durations: None,
        })
    }

    /// The underlying HMM (model units).
    pub fn hmm(&self) -> &Hmm<LfmEmission> {
        &self.hmm
    }

    /// The emission.
    pub fn emission(&self) -> &LfmEmission {
        self.hmm.emission()
    }

    /// Output names.
    pub fn outputs(&self) -> &[String] {
        &self.outputs
    }

    /// `model value = raw value / input_scale`.
    pub fn input_scale(&self) -> f64 {
        self.input_scale
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.hmm.n_states()
    }

    /// The fit report stored with the model, if any.
    pub fn fit_info(&self) -> Option<&FitInfo> {
        self.fit.as_ref()
    }

    /// [`LfmError::InvalidOption`] (`state`) unless `state` is one of the model's.
    pub(crate) fn check_state(&self, state: usize) -> Result<(), LfmError> {
        if state < self.n_states() {
            return Ok(());
        }
        Err(OptionError::new(
            FitOption::State,
            state,
            format!("a state index below {}", self.n_states()),
        )
        .into())
    }

    /// The same model evaluated in another first-point mode.
    pub fn with_first_point(self, first_point: FirstPoint) -> Self {
        let (pi, a, em) = self.hmm.into_parts();
        let hmm =
            Hmm::new(pi, a, em.with_first_point(first_point)).expect("same validated parameters");
        Self { hmm, ..self }
    }

    fn to_model_units(&self, t: &Trajectory) -> Result<Trajectory, LfmError> {
        let d = self.emission().n_outputs();
        let s = self.segment_lengths().0;
        if self.durations.is_some() && self.emission().first_point() != FirstPoint::Condition {
            return Err(OptionError::new(
                FitOption::FirstPoint,
                self.emission().first_point(),
                "condition with variable-length segments",
            )
            .into());
        }
        check_trajectories(std::slice::from_ref(t), d, s)?;
        Ok(t.scaled(1.0 / self.input_scale))
    }

    /// The shortest and longest segment in frames (equal for fixed-length segments).
    pub fn segment_lengths(&self) -> (usize, usize) {
        let s = self.emission().segment_len();
        self.durations.as_ref().map_or((s, s), |d| (d.min, d.max))
    }

    /// The segment durations of a model with variable-length segments (`None`: fixed).
    pub fn durations(&self) -> Option<&Durations> {
        self.durations.as_ref()
    }

    /// The same model with variable-length segments of the given durations (`docs/model.md`,
    /// *Variable-length segments*): the longest must be the emission's segment length.
    ///
    /// # Errors
    /// [`LfmError::InvalidModel`] for durations that do not fit the model (another number of
    /// states, a longest segment other than the sample locations', probabilities that are
    /// negative or do not sum to 1, joint mode).
    pub fn with_durations(mut self, durations: Durations) -> Result<Self, LfmError> {
        let bad = |reason: String| LfmError::InvalidModel {
            field: "states[].duration".into(),
            reason,
        };
        let em = self.emission();
        if durations.max != em.segment_len() || durations.min < 2 || durations.min > durations.max {
            return Err(bad(format!(
                "min {} and max {}; expected 2 <= min <= max = {} (the sample locations)",
                durations.min,
                durations.max,
                em.segment_len()
            )));
        }
        if durations.pmf.len() != self.n_states() {
            return Err(bad(format!(
                "{} distributions for {} states",
                durations.pmf.len(),
                self.n_states()
            )));
        }
        let w = durations.max - durations.min + 1;
        for (k, row) in durations.pmf.iter().enumerate() {
            let sum: f64 = row.iter().sum();
            if row.len() != w
                || row.iter().any(|p| !(p.is_finite() && *p >= 0.0))
                || (sum - 1.0).abs() > 1e-9
            {
                return Err(bad(format!(
                    "state {k}: {} probabilities summing to {sum}; expected {w} in [0, 1] \
                     summing to 1",
                    row.len()
                )));
            }
        }
        if em.first_point() != FirstPoint::Condition {
            return Err(bad("variable-length segments need condition mode".into()));
        }
        self.durations = (durations.min < durations.max).then_some(durations);
        Ok(self)
    }

    /// The explicit-duration view of the model (variable-length segments only).
    fn semi(&self) -> Option<SemiLfm> {
        let d = self.durations.as_ref()?;
        Some(SemiLfm {
            initial: self.hmm.initial_probs().to_vec(),
            transition: self.hmm.transition_matrix().to_rows(),
            durations: d.clone(),
            emission: self.emission().clone(),
        })
    }

    /// The values a variable-length segmentation of `t` ending at `end` covers: every
    /// observed value after the first frame, and the first frame's under a learned start
    /// (`semi::value_count`).
    fn semi_values(&self, t: &Trajectory, end: usize) -> usize {
        crate::semi::value_count(t, end, self.emission().has_start())
    }

    /// [`LfmError::InvalidOption`] for a call that needs fixed-length segments.
    pub(crate) fn fixed_only(&self, what: &str) -> Result<(), LfmError> {
        match &self.durations {
            None => Ok(()),
            Some(d) => Err(LfmError::InvalidSpec {
                what: "model",
                item: format!("with segments of {}-{} frames", d.min, d.max),
                reason: format!("{what} need fixed-length segments in this version"),
            }),
        }
    }

    /// Values one segment's density covers in this model's first-point mode.
    fn values_per_segment(&self) -> usize {
        let em = self.emission();
        values_per_segment(em.first_point(), em.segment_len(), em.n_outputs())
    }

    /// `−ln c` per value: what turns a model-unit log density into the user's units.
    fn log_jacobian_per_value(&self) -> f64 {
        -self.input_scale.ln()
    }

    /// The emission log-density of every segment under every state (`N × K`, user units).
    ///
    /// # Errors
    /// A trajectory of the wrong width or shorter than one segment.
    pub fn emission_log_densities(&self, t: &Trajectory) -> Result<RowMatrix, LfmError> {
        self.fixed_only("per-segment emission densities")?;
        let per_value = self.log_jacobian_per_value();
        let model = self.to_model_units(t)?;
        let mut m = self.hmm.log_likelihoods(&model)?;
        // the first segment's density also covers the first frame under a learned start
        for (n, values) in self
            .emission()
            .segment_values(&model)
            .into_iter()
            .enumerate()
        {
            for v in m.row_mut(n) {
                *v += values as f64 * per_value;
            }
        }
        Ok(m)
    }

    /// The Viterbi path: one state per segment.
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn segment(&self, t: &Trajectory) -> Result<Segmentation, LfmError> {
        let model = self.to_model_units(t)?;
        if let Some(semi) = self.semi() {
            let path = semi.segment(&model)?;
            let end = path.segments.last().map_or(0, |x| x.start + x.frames - 1);
            return Ok(Segmentation {
                log_probability: path.log_probability
                    + self.semi_values(&model, end) as f64 * self.log_jacobian_per_value(),
                states: path.segments.iter().map(|x| x.state).collect(),
                start_frames: path.segments.iter().map(|x| x.start).collect(),
                end_frames: path
                    .segments
                    .iter()
                    .map(|x| x.start + x.frames - 1)
                    .collect(),
            });
        }
        let v = self.hmm.viterbi(&model)?;
        let s = self.emission().segment_len();
        let start_frames: Vec<usize> = (0..v.states.len())
            .map(|n| Trajectory::segment_start(n, s))
            .collect();
        let n_values: usize = self.emission().segment_values(&model).iter().sum();
        Ok(Segmentation {
            log_probability: v.log_probability + n_values as f64 * self.log_jacobian_per_value(),
            states: v.states,
            end_frames: start_frames.iter().map(|b| b + s - 1).collect(),
            start_frames,
        })
    }

    /// Posterior state probabilities `γ` (`N × K`).
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn posteriors(&self, t: &Trajectory) -> Result<RowMatrix, LfmError> {
        self.fixed_only("per-segment posteriors")?;
        Ok(self
            .hmm
            .posteriors(&self.to_model_units(t)?, Pairwise::None)?
            .gamma)
    }

    /// Full forward–backward output (γ and, on request, pairwise posteriors).
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn forward_backward(
        &self,
        t: &Trajectory,
        pairwise: Pairwise,
    ) -> Result<hmm::Posteriors, LfmError> {
        self.fixed_only("per-segment posteriors")?;
        Ok(self.hmm.posteriors(&self.to_model_units(t)?, pairwise)?)
    }

    /// `log p(Y)` in the user's units (the log density of the data as given).
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn score(&self, t: &Trajectory) -> Result<f64, LfmError> {
        let model = self.to_model_units(t)?;
        if let Some(semi) = self.semi() {
            let (ll, end) = semi.score(&model)?;
            return Ok(ll + self.semi_values(&model, end) as f64 * self.log_jacobian_per_value());
        }
        let n_values: usize = self.emission().segment_values(&model).iter().sum();
        Ok(self.hmm.score(&model)? + n_values as f64 * self.log_jacobian_per_value())
    }

    /// [`HmmLfm::score`] with what it covers (segments, frames, values) and the log-likelihood
    /// of every segment given the ones before it.
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn score_details(&self, t: &Trajectory) -> Result<ScoreDetails, LfmError> {
        let model = self.to_model_units(t)?;
        let em = self.emission();
        if let Some(semi) = self.semi() {
            // segments: those of the Viterbi path; no per-segment figures (the segmentation
            // is uncertain)
            let (ll, end) = semi.score(&model)?;
            let n_values = self.semi_values(&model, end);
            return Ok(ScoreDetails {
                log_likelihood: ll + n_values as f64 * self.log_jacobian_per_value(),
                n_segments: semi.segment(&model)?.segments.len(),
                n_frames: end + usize::from(em.has_start()),
                n_values,
                per_segment: Vec::new(),
            });
        }
        let n_segments = model.n_segments(em.segment_len());
        let per_value = self.log_jacobian_per_value();
        let values = em.segment_values(&model);
        let per_segment: Vec<f64> = self
            .hmm
            .step_scores(&model)?
            .into_iter()
            .zip(&values)
            .map(|(v, &n)| v + n as f64 * per_value)
            .collect();
        let n_values: usize = values.iter().sum();
        let n_frames =
            n_segments * self.values_per_segment() / em.n_outputs() + usize::from(em.has_start());
        Ok(ScoreDetails {
            log_likelihood: self.hmm.score(&model)? + n_values as f64 * per_value,
            n_segments,
            n_frames,
            n_values,
            per_segment,
        })
    }

    /// Samples a trajectory of `n_segments` segments (`N(S−1)+1` frames, user units) starting
    /// at 0, and its states. Deterministic given `seed`.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] for zero segments; engine errors.
    pub fn sample(
        &self,
        n_segments: usize,
        seed: u64,
    ) -> Result<(Trajectory, Vec<usize>), LfmError> {
        if n_segments == 0 {
            return Err(OptionError::new(FitOption::Segments, 0, "a whole number >= 1").into());
        }
        let (t, segments) = self.sample_segments(n_segments, seed)?;
        Ok((t, segments.iter().map(|x| x.state).collect()))
    }

    /// [`HmmLfm::sample`] with every segment's first frame and number of frames (drawn from
    /// its state's durations with variable-length segments).
    ///
    /// # Errors
    /// As [`HmmLfm::sample`].
    pub fn sample_segments(
        &self,
        n_segments: usize,
        seed: u64,
    ) -> Result<(Trajectory, Vec<hmm::semi::Segment>), LfmError> {
        if n_segments == 0 {
            return Err(OptionError::new(FitOption::Segments, 0, "a whole number >= 1").into());
        }
        if let Some(semi) = self.semi() {
            let (t, segs) = semi.sample(n_segments, seed)?;
            return Ok((t.scaled(self.input_scale), segs));
        }
        let s = self.hmm.sample_seeded(n_segments, seed)?;
        let len = self.emission().segment_len();
        let segments = s
            .states
            .iter()
            .enumerate()
            .map(|(n, &state)| hmm::semi::Segment {
                start: n * (len - 1),
                frames: len,
                state,
            })
            .collect();
        Ok((s.sequence.scaled(self.input_scale), segments))
    }

    /// Predictive mean and variance of the noise-free outputs at `times` (each in
    /// `[χ_0, χ_{S−1}]`) for a segment in state `state` that starts at `start` (its first
    /// sample, `D` values, user units) and has the observations `observed` (`(time, output,
    /// value)`, any subset, user units). Results are time-major (`times.len() · D`), user units.
    ///
    /// # Errors
    /// Bad state, output, shapes or times.
    pub fn predict(
        &self,
        state: usize,
        start: &[f64],
        observed: &[(f64, usize, f64)],
        times: &[f64],
    ) -> Result<(Vec<f64>, Vec<f64>), LfmError> {
        let em = self.emission();
        let d = em.n_outputs();
        self.check_state(state)?;
        if start.len() != d {
            return Err(KernelError::ShapeMismatch {
                name: "start",
                expected: d,
                found: start.len(),
            }
            .into());
        }
        let chi = em.sample_locations();
        let (lo, hi) = (chi[0], chi[chi.len() - 1]);
        for (i, &t) in times.iter().enumerate() {
            if !(t >= lo && t <= hi) {
                return Err(OptionError::new(
                    FitOption::PredictTimes,
                    format!("times[{i}] = {t}"),
                    format!("a time in [{lo}, {hi}]"),
                )
                .into());
            }
        }
        let st = &em.states()[state];
        // the first sample is observed (residual 0) for every output
        let mut ot: Vec<f64> = vec![lo; d];
        let mut oo: Vec<usize> = (0..d).collect();
        let mut oy: Vec<f64> = vec![0.0; d];
        for &(t, o, y) in observed {
            if o >= d {
                return Err(KernelError::OutputOutOfRange {
                    name: "observed",
                    index: ot.len() - d,
                    output: o,
                    n_outputs: d,
                }
                .into());
            }
            if t == lo {
                continue;
            }
            ot.push(t);
            oo.push(o);
            oy.push((y - start[o]) / self.input_scale);
        }
        let (nt, no) = crate::kernel::grid_points(d, times);
        let (mean, cov) = crate::gp::predict_lfm(&st.params, &st.noise, &ot, &oo, &oy, &nt, &no)?;
        let s2 = self.input_scale * self.input_scale;
        let m = mean
            .iter()
            .enumerate()
            .map(|(i, v)| start[no[i]] + v * self.input_scale)
            .collect();
        let var = (0..mean.len()).map(|i| cov[(i, i)].max(0.0) * s2).collect();
        Ok((m, var))
    }

    /// The model as version-2 JSON (pretty-printed; `docs/format.md`).
    pub fn to_json(&self) -> String {
        let em = self.emission();
        let file = ModelFile {
            format: MODEL_FORMAT.into(),
            version: MODEL_VERSION,
            outputs: self.outputs.clone(),
            sample_locations: em.sample_locations().to_vec(),
            first_point: em.first_point(),
            input_scale: self.input_scale,
            initial_probs: self.hmm.initial_probs().to_vec(),
            transition_matrix: self.hmm.transition_matrix().to_rows(),
            states: em
                .states()
                .iter()
                .map(|s| {
                    let p = &s.params;
                    let q = p.n_forces();
                    StateFile {
                        spring: p.spring().to_vec(),
                        damper: p.damper().to_vec(),
                        sensitivity: p
                            .sensitivity_flat()
                            .chunks(q)
                            .map(<[f64]>::to_vec)
                            .collect(),
                        lengthscale: p.lengthscale().to_vec(),
                        noise_var: s.noise.as_slice().to_vec(),
                        duration: None,
                    }
                })
                .enumerate()
                .map(|(k, mut st)| {
                    st.duration = self.durations.as_ref().map(|d| {
                        serde_json::json!({
                            "family": "categorical",
                            "min": d.min,
                            "max": d.max,
                            "pmf": d.pmf[k],
                        })
                    });
                    st
                })
                .collect(),
            start: em
                .has_start()
                .then(|| StartFile {
                    mean: em
                        .states()
                        .iter()
                        .map(|s| s.start.as_ref().map_or_else(Vec::new, |t| t.mean.clone()))
                        .collect(),
                    var: em
                        .states()
                        .iter()
                        .map(|s| s.start.as_ref().map_or_else(Vec::new, |t| t.var.clone()))
                        .collect(),
                })
                .map(|f| serde_json::to_value(f).expect("a start serialises")),
            priors: (!em.priors().is_empty() || self.pseudo_count > 0.0).then(|| PriorsFile {
                transition_pseudo_count: self.pseudo_count,
                parameters: em.priors().to_vec(),
            }),
            constraints: (!em.constraints().is_empty()).then(|| em.constraints().clone()),
            fit: self.fit.clone(),
        };
        serde_json::to_string_pretty(&file).expect("a model serialises")
    }

    /// Reads model JSON of version 1 or 2 (`docs/format.md`), validating every field with
    /// messages that name it.
    ///
    /// # Errors
    /// [`LfmError::InvalidModel`] naming the field (`version`, `states[1].spring[0]`,
    /// `transition_matrix[2]`, …) and what was expected.
    pub fn from_json(s: &str) -> Result<Self, LfmError> {
        let bad = |field: String, reason: String| LfmError::InvalidModel { field, reason };
        let file: ModelFile = serde_json::from_str(s)
            .map_err(|e| bad("(document)".into(), format!("not a valid model JSON: {e}")))?;
        if file.format != MODEL_FORMAT {
            return Err(bad(
                "format".into(),
                format!("{:?}; expected {MODEL_FORMAT:?}", file.format),
            ));
        }
        if !(1..=MODEL_VERSION).contains(&file.version) {
            return Err(bad(
                "version".into(),
                format!(
                    "{}; this build reads versions 1 to {MODEL_VERSION}",
                    file.version
                ),
            ));
        }
        // Reserved fields of version 2: read, but not yet used by this build.
        let reserved = |field: &str, present: bool| {
            if !present {
                return Ok(());
            }
            if file.version < 2 {
                return Err(bad(field.into(), "is not a field of version 1".into()));
            }
            Err(bad(
                field.into(),
                "is reserved for a newer hmmlfm (this build does not evaluate it and will not \
                 guess); remove it or use a newer version"
                    .into(),
            ))
        };
        if file.version < 2 {
            reserved("start", file.start.is_some())?;
            reserved("priors", file.priors.is_some())?;
            reserved("constraints", file.constraints.is_some())?;
        }
        let durations = read_durations(&file.states, file.sample_locations.len(), &bad)?;
        let k = file.states.len();
        if k == 0 {
            return Err(bad(
                "states".into(),
                "empty; expected at least one state".into(),
            ));
        }
        let d = file.outputs.len();
        if d == 0 {
            return Err(bad(
                "outputs".into(),
                "empty; expected at least one output name".into(),
            ));
        }
        if !(file.input_scale > 0.0 && file.input_scale.is_finite()) {
            return Err(bad(
                "input_scale".into(),
                format!("{}; expected a positive number", file.input_scale),
            ));
        }
        let chi = &file.sample_locations;
        if chi.len() < 2 {
            return Err(bad(
                "sample_locations".into(),
                format!("has {} entries, expected at least 2", chi.len()),
            ));
        }
        for (i, w) in chi.windows(2).enumerate() {
            if !(w[0] >= 0.0 && w[1] > w[0] && w[1].is_finite()) {
                return Err(bad(
                    format!("sample_locations[{}]", i + 1),
                    "expected non-negative, strictly increasing times".into(),
                ));
            }
        }
        let q = file.states[0].lengthscale.len();
        let mut states = Vec::with_capacity(k);
        for (si, st) in file.states.iter().enumerate() {
            states.push(state_of_file(si, st, d, q)?);
        }
        let start: Option<StartFile> = file
            .start
            .clone()
            .map(serde_json::from_value)
            .transpose()
            .map_err(|e| {
            bad(
                "start".into(),
                format!("{e}; expected {{\"mean\": [K][D], \"var\": [K][D]}}"),
            )
        })?;
        if let Some(start) = &start {
            for (name, rows) in [("mean", &start.mean), ("var", &start.var)] {
                if rows.len() != k {
                    return Err(bad(
                        format!("start.{name}"),
                        format!("has {} rows, expected {k} (one per state)", rows.len()),
                    ));
                }
                for (si, row) in rows.iter().enumerate() {
                    if row.len() != d {
                        return Err(bad(
                            format!("start.{name}[{si}]"),
                            format!("has {} entries, expected {d} (one per output)", row.len()),
                        ));
                    }
                    for (o, &x) in row.iter().enumerate() {
                        let ok = if name == "var" {
                            x > 0.0 && x.is_finite()
                        } else {
                            x.is_finite()
                        };
                        if !ok {
                            return Err(bad(
                                format!("start.{name}[{si}][{o}]"),
                                format!(
                                    "{x}; expected a {}",
                                    if name == "var" {
                                        "positive number"
                                    } else {
                                        "finite number"
                                    }
                                ),
                            ));
                        }
                    }
                }
            }
            for (si, st) in states.iter_mut().enumerate() {
                st.start = Some(crate::emission::StartDist {
                    mean: start.mean[si].clone(),
                    var: start.var[si].clone(),
                });
            }
        }
        let mut emission = LfmEmission::new(chi.clone(), file.first_point, states)
            .map_err(|e| bad("states".into(), format!("covariance cannot be used: {e}")))?;
        let spec_field = |field: &str, e: LfmError| match e {
            LfmError::InvalidSpec { item, reason, .. } => {
                bad(field.into(), format!("{item}: {reason}"))
            }
            other => bad(field.into(), other.to_string()),
        };
        let mut pseudo_count = 0.0;
        if let Some(p) = file.priors {
            if !(p.transition_pseudo_count >= 0.0 && p.transition_pseudo_count.is_finite()) {
                return Err(bad(
                    "priors.transition_pseudo_count".into(),
                    format!(
                        "{}; expected a finite number >= 0",
                        p.transition_pseudo_count
                    ),
                ));
            }
            pseudo_count = p.transition_pseudo_count;
            emission = emission
                .with_priors(p.parameters)
                .map_err(|e| spec_field("priors.parameters", e))?;
        }
        if let Some(c) = file.constraints {
            emission = emission
                .with_constraints(c)
                .map_err(|e| spec_field("constraints", e))?;
        }
        // π and A: shapes here (to name the row), values by the engine's own validation
        if file.transition_matrix.len() != k {
            return Err(bad(
                "transition_matrix".into(),
                format!(
                    "has {} rows, expected {k} (one per state)",
                    file.transition_matrix.len()
                ),
            ));
        }
        for (i, row) in file.transition_matrix.iter().enumerate() {
            if row.len() != k {
                return Err(bad(
                    format!("transition_matrix[{i}]"),
                    format!("has {} entries, expected {k}", row.len()),
                ));
            }
        }
        if file.initial_probs.len() != k {
            return Err(bad(
                "initial_probs".into(),
                format!(
                    "has {} entries, expected {k} (one per state)",
                    file.initial_probs.len()
                ),
            ));
        }
        let a = RowMatrix::from_rows(&file.transition_matrix)
            .map_err(|e| bad("transition_matrix".into(), e.to_string()))?;
        let hmm = Hmm::new(file.initial_probs, a, emission).map_err(|e| {
            let (field, reason) = engine_field(&e);
            bad(field, reason)
        })?;
        let mut fit = file.fit;
        if file.version == 1
            && let Some(f) = fit.as_mut()
        {
            f.units = "model".into();
        }
        let model = Self {
            outputs: file.outputs,
            input_scale: file.input_scale,
            hmm,
            fit,
            pseudo_count,
            durations: None,
        };
        match durations {
            None => Ok(model),
            Some(d) => model
                .with_durations(d)
                .map_err(|e| bad("states[].duration".into(), e.to_string())),
        }
    }
}

/// The states' `duration` objects (`docs/format.md`): all or none, the same `min` and `max`
/// (`max` = the number of sample locations), family `categorical` (`pmf`, one probability
/// per duration) or `uniform`.
fn read_durations(
    states: &[StateFile],
    n_locations: usize,
    bad: &dyn Fn(String, String) -> LfmError,
) -> Result<Option<Durations>, LfmError> {
    if states.iter().all(|s| s.duration.is_none()) {
        return Ok(None);
    }
    let mut min_max = None;
    let mut pmf = Vec::with_capacity(states.len());
    for (i, st) in states.iter().enumerate() {
        let field = format!("states[{i}].duration");
        let Some(v) = &st.duration else {
            return Err(bad(
                field,
                "missing; every state or none has a duration".into(),
            ));
        };
        let obj = v
            .as_object()
            .ok_or_else(|| bad(field.clone(), "expected an object".into()))?;
        let get_usize = |name: &str| -> Result<usize, LfmError> {
            obj.get(name)
                .and_then(serde_json::Value::as_u64)
                .map(|x| x as usize)
                .ok_or_else(|| bad(format!("{field}.{name}"), "expected a whole number".into()))
        };
        let (min, max) = (get_usize("min")?, get_usize("max")?);
        if min < 2 || max < min || max != n_locations {
            return Err(bad(
                field,
                format!(
                    "min {min}, max {max}; expected 2 <= min <= max = {n_locations} (the \
                     sample locations)"
                ),
            ));
        }
        if min_max.is_some_and(|m| m != (min, max)) {
            return Err(bad(field, "every state needs the same min and max".into()));
        }
        min_max = Some((min, max));
        let w = max - min + 1;
        let family = obj.get("family").and_then(serde_json::Value::as_str);
        let row: Vec<f64> = match family {
            Some("categorical") => {
                let p = obj
                    .get("pmf")
                    .and_then(serde_json::Value::as_array)
                    .ok_or_else(|| bad(format!("{field}.pmf"), "expected an array".into()))?;
                p.iter()
                    .map(|x| {
                        x.as_f64()
                            .ok_or_else(|| bad(format!("{field}.pmf"), "expected numbers".into()))
                    })
                    .collect::<Result<_, _>>()?
            }
            Some("uniform") => vec![1.0 / w as f64; w],
            other => {
                return Err(bad(
                    format!("{field}.family"),
                    format!(
                        "{}; this build reads \"categorical\" and \"uniform\"",
                        other.map_or("missing".to_string(), |f| format!("{f:?}"))
                    ),
                ));
            }
        };
        for key in obj.keys() {
            if !["family", "min", "max", "pmf"].contains(&key.as_str()) {
                return Err(bad(format!("{field}.{key}"), "unknown field".into()));
            }
        }
        pmf.push(row);
    }
    let (min, max) = min_max.expect("at least one state");
    Ok(Some(Durations { min, max, pmf }))
}

/// The model-file field an engine validation error is about, and the reason.
fn engine_field(e: &hmm::HmmError) -> (String, String) {
    use hmm::HmmError as H;
    match e {
        H::InvalidInitialProbability { state, value } => (
            format!("initial_probs[{state}]"),
            format!("{value}; expected a probability in [0, 1]"),
        ),
        H::InvalidTransitionProbability { row, column, value } => (
            format!("transition_matrix[{row}][{column}]"),
            format!("{value}; expected a probability in [0, 1]"),
        ),
        H::InitialNotStochastic { sum } => {
            ("initial_probs".into(), format!("sums to {sum}, expected 1"))
        }
        H::TransitionRowNotStochastic { row, sum } => (
            format!("transition_matrix[{row}]"),
            format!("sums to {sum}, expected 1"),
        ),
        other => ("initial_probs/transition_matrix".into(), other.to_string()),
    }
}

/// One state of a model file, validated; `si` names it in messages.
fn state_of_file(si: usize, st: &StateFile, d: usize, q: usize) -> Result<LfmState, LfmError> {
    let bad = |field: String, reason: String| LfmError::InvalidModel { field, reason };
    let f = |name: &str| format!("states[{si}].{name}");
    let check_len = |name: &str, len: usize, want: usize| {
        if len == want {
            Ok(())
        } else {
            Err(bad(f(name), format!("has {len} entries, expected {want}")))
        }
    };
    check_len("spring", st.spring.len(), d)?;
    check_len("damper", st.damper.len(), d)?;
    check_len("noise_var", st.noise_var.len(), d)?;
    check_len("sensitivity", st.sensitivity.len(), d)?;
    check_len("lengthscale", st.lengthscale.len(), q)?;
    if q == 0 {
        return Err(bad(
            f("lengthscale"),
            "empty; expected at least one latent force".into(),
        ));
    }
    for (name, v) in [
        ("spring", &st.spring),
        ("damper", &st.damper),
        ("lengthscale", &st.lengthscale),
        ("noise_var", &st.noise_var),
    ] {
        for (i, &x) in v.iter().enumerate() {
            if !(x > 0.0 && x.is_finite()) {
                return Err(bad(
                    format!("states[{si}].{name}[{i}]"),
                    format!("{x}; expected a positive number"),
                ));
            }
        }
    }
    let mut flat = Vec::with_capacity(d * q);
    for (i, row) in st.sensitivity.iter().enumerate() {
        if row.len() != q {
            return Err(bad(
                format!("states[{si}].sensitivity[{i}]"),
                format!("has {} entries, expected {q}", row.len()),
            ));
        }
        for (j, &x) in row.iter().enumerate() {
            if !x.is_finite() {
                return Err(bad(
                    format!("states[{si}].sensitivity[{i}][{j}]"),
                    format!("{x}; expected a finite number"),
                ));
            }
        }
        flat.extend_from_slice(row);
    }
    let params = LfmParams::from_flat(
        st.spring.clone(),
        st.damper.clone(),
        flat,
        st.lengthscale.clone(),
    )
    .map_err(|e| bad(f("params"), e.to_string()))?;
    let noise =
        NoiseVar::new(st.noise_var.clone()).map_err(|e| bad(f("noise_var"), e.to_string()))?;
    Ok(LfmState::new(params, noise))
}

/// The model JSON, versions 1 and 2 (`docs/format.md`). The optional fields of version 2 are
/// kept as raw JSON: this build rejects them with a message (see [`HmmLfm::from_json`]).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    format: String,
    version: u32,
    outputs: Vec<String>,
    sample_locations: Vec<f64>,
    first_point: FirstPoint,
    input_scale: f64,
    initial_probs: Vec<f64>,
    transition_matrix: Vec<Vec<f64>>,
    states: Vec<StateFile>,
    /// Kept raw so that a version-1 file with the field is named as such (see
    /// [`HmmLfm::from_json`]); its shape is [`StartFile`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    start: Option<serde_json::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    priors: Option<PriorsFile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    constraints: Option<Constraints>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fit: Option<FitInfo>,
}

/// The `start` field of a model file: per state, the mean and variance of the first frame.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StartFile {
    mean: Vec<Vec<f64>>,
    var: Vec<Vec<f64>>,
}

/// The `priors` field of a model file.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PriorsFile {
    #[serde(default)]
    transition_pseudo_count: f64,
    #[serde(default)]
    parameters: Vec<Prior>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile {
    spring: Vec<f64>,
    damper: Vec<f64>,
    sensitivity: Vec<Vec<f64>>,
    lengthscale: Vec<f64>,
    noise_var: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    duration: Option<serde_json::Value>,
}
