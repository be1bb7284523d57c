//! Variable-length segments: an explicit-duration HMM whose states are latent force models
//! (`docs/model.md`, *Variable-length segments*).
//!
//! Each state `k` has a distribution `p_k(d)` of a segment's number of frames on
//! `min … max` (categorical: any shape, learnt by EM from expected counts with a pseudo-count).
//! A segment of `d` frames is the state's LFM at the first `d` of the `max` sample locations,
//! conditioned on its first sample as in the fixed-length model; consecutive segments share
//! their boundary frame. With time-major ordering the covariance of a `d`-frame segment is the
//! leading `dD × dD` block of the `max`-frame one, so one Cholesky factor `L` per state serves
//! every duration and one triangular solve `z = L⁻¹ r` per start frame and state gives the
//! log-densities of all durations at once by cumulative sums of `z²` and `log L_ii`.
//!
//! **Learning.** EM treats a `d`-frame segment as a `max`-frame window whose frames after the
//! `d`-th are unobserved (their distribution given the segment is the GP's, so the window's
//! marginal is the segment's density: an exact data augmentation), and accumulates the expected
//! scatter of the windows. With `X = L⁻¹`, `z_b = X r_b` and `τ_b(f) = Σ_{d > f} w(b, d)` the
//! posterior weight of the segments starting at `b` that cover frame `f`,
//!
//! ```text
//! Σ_k = L (M − diag(c)) Lᵀ + N_k K,   M_ij = Σ_b τ_b(f_i) z_bi z_bj (j ≤ i),   c_i = Σ_b τ_b(f_i)
//! ```
//!
//! (`f_i` the frame of entry `i`): per state and sequence one product for the lower triangle
//! of `M`, and `L (Σ_sequences M − diag(c)) Lᵀ` once per state and E-step (the states of a
//! sequence in parallel); with one length class (below) the M-step of the LFM
//! parameters is the fixed-length one on `(N_k, Σ_k)`, so EM is monotone. A complete window
//! (`d = max`) gives `r rᵀ` exactly.
//!
//! **Length classes.** Padding every segment to `max` frames leaves most of a window
//! unobserved when segments are short, and EM then creeps. So the lengths are grouped into
//! classes ([`length_classes`], ratio [`SemiFitOptions::class_ratio`]), and a complete segment
//! is padded only to the longest length of its class: each class accumulates the statistics
//! above on its leading rows (the same `z`: `L` is lower triangular), and the M-step maximises
//! the sum of the classes' objectives, each on the leading block of `K` ([`LfmStats::blocks`],
//! [`crate::gp::stats_objective_nested`]: one factorisation for all). Every class is an exact
//! augmentation, so EM stays monotone with the same fixed points; ratio 1 pads no complete
//! segment. Segments with missing values keep their expected statistics on the whole window
//! (padded to `max`, with the longest class).
//!
//! **Acceleration.** After every two iterations the fit tries a SQUAREM extrapolation along them
//! ([`hmm::accel`]; `docs/model.md`, *Accelerated EM*) and keeps it only when its objective is
//! higher ([`SemiFitOptions::accelerate`]).
//!
//! **Screening.** EM over segmentations costs far more per iteration than the fixed-length
//! start, so with several restarts the fit narrows them down in three rounds: every restart
//! runs its start and one evaluation over segmentations (in parallel); the
//! [`SemiFitOptions::screen_keep`] with the highest objectives there run
//! [`SemiFitOptions::screen_iter`] EM iterations (in parallel); the one with the highest
//! objective then goes on to convergence, resumed exactly where it paused (the same result as
//! if it had not), and the others are reported as screened (the short-runs strategy of
//! Biernacki, Celeux & Govaert 2003, *Choosing starting values for the EM algorithm*).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, PoisonError};

use faer::Mat;
use faer::linalg::triangular_solve::solve_lower_triangular_in_place;
use hmm::semi::{SegmentTable, SemiPosteriors, semi_forward_backward, semi_viterbi};
use hmm::{Emission, LearnEmission, MStep, RowMatrix};
use rand::Rng;
use rand::SeedableRng;
use rayon::prelude::*;

use crate::emission::{FirstPoint, LfmEmission, LfmInit, LfmStats};
use crate::error::KernelError;
use crate::lfm_error::LfmError;
use crate::missing::{Expected, Prefixes, SegmentObs};
use crate::trajectory::Trajectory;

use crate::gp::{BlockStats, LN_2PI};

/// The pseudo-count added to every duration's expected count in the M-step: a weak
/// Dirichlet prior that keeps durations never seen in a fit possible.
pub const DURATION_PSEUDO_COUNT: f64 = 0.1;

/// How many restarts of a screened variable-length fit run the screening iterations
/// ([`SemiFitOptions::screen_keep`]; `docs/model.md`, *Screening of restarts*).
pub const SCREEN_KEEP: usize = 2;

/// The default ratio of the longest lengths of consecutive length classes of a
/// variable-length fit's M-step ([`SemiFitOptions::class_ratio`], [`length_classes`]; module
/// documentation, *Length classes*): 5–40 frames fall into five classes. Against one class (every
/// segment padded to `max` frames, `f64::INFINITY`) EM climbs faster per iteration and ends
/// higher (`docs/model.md`, *Length classes*).
pub const CLASS_RATIO: f64 = 1.5;

/// The length classes of EM over segmentations: the longest segment length (frames) of each
/// class, ascending, the last `max`. From `max` down, each class's longest length is the
/// previous one's divided by `ratio` (rounded down) while that is at least `min`; a class
/// holds the lengths above the next shorter class's longest. `ratio` 1 (or below) gives every
/// length its own class, `ratio` above `max / min` (or infinite, or NaN) one class.
pub fn length_classes(min: usize, max: usize, ratio: f64) -> Vec<usize> {
    let mut tops = vec![max];
    let mut top = max;
    loop {
        let next = if ratio <= 1.0 {
            top.saturating_sub(1)
        } else {
            (top as f64 / ratio).floor() as usize
        };
        if next < min || next >= top {
            break;
        }
        tops.push(next);
        top = next;
    }
    tops.reverse();
    tops
}

/// Per-state segment durations: a categorical distribution on `min … max` frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Durations {
    /// Shortest segment (frames, `≥ 2`).
    pub min: usize,
    /// Longest segment (frames, `≥ min`).
    pub max: usize,
    /// Per state, `p_k(d)` for `d = min … max` (each row sums to 1).
    pub pmf: Vec<Vec<f64>>,
}

impl Durations {
    /// Every duration equally likely, for `n_states` states.
    ///
    /// # Errors
    /// [`KernelError::ShapeMismatch`] for `min < 2` or `max < min`.
    pub fn uniform(n_states: usize, min: usize, max: usize) -> Result<Self, LfmError> {
        if min < 2 || max < min {
            return Err(KernelError::ShapeMismatch {
                name: "segment durations (2 <= min <= max)",
                expected: min.max(2),
                found: if min < 2 { min } else { max },
            }
            .into());
        }
        let w = max - min + 1;
        Ok(Self {
            min,
            max,
            pmf: vec![vec![1.0 / w as f64; w]; n_states],
        })
    }

    /// `log p_k(d)` as a `K × (max − min + 1)` matrix.
    pub fn log_matrix(&self) -> RowMatrix {
        let w = self.max - self.min + 1;
        let data = self.pmf.iter().flatten().map(|p| p.ln()).collect();
        RowMatrix::from_vec(self.pmf.len(), w, data).expect("shape")
    }

    /// The mean duration of each state (frames).
    pub fn means(&self) -> Vec<f64> {
        self.pmf
            .iter()
            .map(|row| {
                row.iter()
                    .enumerate()
                    .map(|(i, p)| p * (self.min + i) as f64)
                    .sum()
            })
            .collect()
    }
}

/// An explicit-duration HMM-LFM in model units: `π`, `A`, durations and an emission on the
/// `max`-frame sample locations.
#[derive(Debug, Clone)]
pub struct SemiLfm {
    /// Initial state probabilities.
    pub initial: Vec<f64>,
    /// Transition probabilities (row = from-state; self-transitions allowed).
    pub transition: Vec<Vec<f64>>,
    /// Segment durations.
    pub durations: Durations,
    /// The states' LFMs on the `max` sample locations.
    pub emission: LfmEmission,
}

/// One restart of [`SemiLfm::fit`].
#[derive(Debug, Clone, PartialEq)]
pub struct SemiRestart {
    /// Its final objective (model units).
    pub objective: f64,
    /// Its EM iterations.
    pub iterations: usize,
    /// Whether it converged.
    pub converged: bool,
    /// Whether the observer's stop ended it (before convergence).
    pub stopped: bool,
    /// Whether it was left after the screening iterations because another restart had the
    /// higher objective ([`SemiFitOptions::screen_iter`]).
    pub screened: bool,
    /// Expected number of segments per state at its last evaluation.
    pub state_weights: Vec<f64>,
    /// Its accepted SQUAREM extrapolations.
    pub extrapolations: usize,
}

/// The result of [`SemiLfm::fit`].
#[derive(Debug, Clone)]
pub struct SemiFitReport {
    /// Log-likelihood after each iteration (entry 0: the starting model), model units.
    pub history: Vec<f64>,
    /// The objective EM increases: the log-likelihood plus the log prior of the LFM
    /// parameters and of the durations (the pseudo-count's Dirichlet), model units.
    pub objective: Vec<f64>,
    /// EM iterations of the kept restart.
    pub iterations: usize,
    /// Whether the relative improvement fell below the tolerance.
    pub converged: bool,
    /// Index of the kept restart.
    pub restart: usize,
    /// Every restart, in order.
    pub restarts: Vec<SemiRestart>,
    /// Whether the observer stopped the fit.
    pub stopped: bool,
    /// Expected number of segments per state at the last evaluation.
    pub state_weights: Vec<f64>,
    /// Failures of the LFM M-steps of the kept restart, in order (the state kept its
    /// parameters, or moved to the best improving point the solver found).
    pub warnings: Vec<hmm::FitWarning>,
    /// Accepted SQUAREM extrapolations of the kept restart.
    pub extrapolations: usize,
}

/// Settings of [`SemiLfm::fit`].
#[derive(Debug, Clone)]
pub struct SemiFitOptions {
    /// Number of states.
    pub n_states: usize,
    /// Shortest and longest segment (frames).
    pub min: usize,
    /// Longest segment (frames).
    pub max: usize,
    /// The emission's initialisation (its sample locations are the `max`-frame grid).
    pub init: LfmInit,
    /// Restarts.
    pub n_init: usize,
    /// EM iterations per restart.
    pub max_iter: usize,
    /// With more than one restart, the EM iterations over segmentations the
    /// [`Self::screen_keep`] best restarts run before only the one with the highest objective
    /// goes on to `max_iter` (module documentation, *Screening*); `max_iter` or more runs
    /// every restart to the end.
    pub screen_iter: usize,
    /// With screening, how many restarts — those with the highest objectives at their first
    /// evaluation over segmentations — run the [`Self::screen_iter`] iterations; the others
    /// stop there (module documentation, *Screening*; [`SCREEN_KEEP`] in
    /// [`crate::HmmLfm::fit`]).
    pub screen_keep: usize,
    /// Relative tolerance on the objective of EM over segmentations (the fixed-length start
    /// has its own, [`FixedStart::tol`]).
    pub tol: f64,
    /// Seed.
    pub seed: u64,
    /// Pseudo-count added to every duration's expected count in the M-step.
    pub duration_pseudo_count: f64,
    /// Dirichlet pseudo-count added to the counts of `π` and `A`.
    pub pseudo_count: f64,
    /// How each restart's states begin: `Some`, from a fixed-length fit on `min`-frame
    /// segments (the default of [`crate::HmmLfm::fit`]); `None`, from clusters of the
    /// `min`-frame segments and one M-step each (the fixed-length fit's own start).
    pub fixed_start: Option<FixedStart>,
    /// SQUAREM acceleration (module documentation, *Acceleration*).
    pub accelerate: bool,
    /// The ratio of the length classes of the M-step ([`length_classes`], [`CLASS_RATIO`];
    /// module documentation, *Length classes*): infinite pads every segment to `max` frames.
    pub class_ratio: f64,
}

/// The relative tolerance of a variable-length fit's fixed-length start in
/// [`crate::HmmLfm::fit`] ([`FixedStart::tol`]), or the fit's own tolerance where that is
/// looser. The start is only where EM over segmentations begins, and that EM moves every
/// state at once; run to the fit's `1e-6` the start never met it at the speed target's shape
/// (every start ran its 100 iterations) and cost as much as EM over segmentations. At `1e-3` a
/// start converges after 23–42 iterations, its repairs come earlier, and the fits take a
/// third less time (`docs/model.md`, *Where each restart starts*).
pub const FIXED_START_TOL: f64 = 1e-3;

/// The fixed-length fit each restart of a variable-length fit begins from
/// ([`SemiFitOptions::fixed_start`]): one restart of the engine's EM on `min`-frame segments,
/// with the restart's seed and the fit's `max_iter` and pseudo-count, and these tolerance and
/// repair settings ([`hmm::BaumWelchParams`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedStart {
    /// Relative-improvement tolerance of the start's EM (see [`hmm::BaumWelchParams::tol`]):
    /// when it has converged, and so when its repairs and split trials come, and how much a
    /// split trial must gain to be kept.
    /// [`crate::HmmLfm::fit`] uses [`FIXED_START_TOL`] or the fit's tolerance if looser.
    pub tol: f64,
    /// See [`hmm::BaumWelchParams::repair_share`].
    pub repair_share: f64,
    /// See [`hmm::BaumWelchParams::max_repairs`].
    pub max_repairs: usize,
    /// See [`hmm::BaumWelchParams::split_trials`].
    pub split_trials: usize,
}

/// What a variable-length fit is doing when it reports progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SemiStage {
    /// The restart's fixed-length start ([`FixedStart`]): the log-likelihood and objective
    /// are the fixed-length model's on `min`-frame segments.
    FixedStart,
    /// EM over segmentations.
    Em,
}

/// One report of [`SemiLfm::fit`] to its observer (model units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SemiProgress {
    /// What is being fitted.
    pub stage: SemiStage,
    /// Restart index (0-based).
    pub restart: usize,
    /// M-steps done so far in this stage of the restart.
    pub iteration: usize,
    /// Log-likelihood of the current model.
    pub log_likelihood: f64,
    /// Log-likelihood plus log prior.
    pub objective: f64,
}

/// The SQUAREM extrapolation (Varadhan & Roland 2008, scheme S3) from `x0` through `x1` to
/// `model` (coordinates of [`SemiLfm::coords`]): with `r = x₁ − x₀`, `v = x₂ − 2x₁ + x₀` and
/// `α = −‖r‖/‖v‖` clamped to `[−alpha_max, −1]`, the model at `x₀ − 2αr + α²v` (`None` when
/// the parameters there are not valid) and `α`; `None` when there is no step (`α = −1`, the
/// point is `model` itself, or nothing moved).
/// Coordinates that did not move keep `model`'s values exactly; probabilities are
/// extrapolated as they are (an entry that would not stay positive takes a tenth of its value
/// at `x₂`) and renormalised.
fn extrapolate(
    x0: &[f64],
    x1: &[f64],
    model: &SemiLfm,
    alpha_max: f64,
) -> Option<(Option<SemiLfm>, f64)> {
    let x2 = model.coords();
    let mut keep = hmm::accel::unmoved(x0, x1, &x2);
    // a probability vector is extrapolated as a whole (it is renormalised) or not at all
    let ne = model.emission.n_coords();
    for (lo, hi) in model.probability_blocks() {
        let block = ne + lo..ne + hi;
        let all = keep[block.clone()].iter().all(|&k| k);
        keep[block].fill(all);
    }
    let (x, alpha) = hmm::accel::squarem_point(x0, x1, &x2, &keep, alpha_max)?;
    let mut cand = model.clone();
    if cand.emission.set_coords(&x[..ne], &keep[..ne]).is_err() {
        return Some((None, alpha));
    }
    let mut at = ne;
    let mut set = |p: &mut Vec<f64>| -> Option<()> {
        let m = p.len();
        if !keep[at..at + m].iter().all(|&k| k) {
            *p = hmm::accel::probabilities(&x[at..at + m], p)?;
        }
        at += m;
        Some(())
    };
    let valid = set(&mut cand.initial).is_some()
        && cand.transition.iter_mut().all(|row| set(row).is_some())
        && cand.durations.pmf.iter_mut().all(|row| set(row).is_some());
    if !valid {
        return Some((None, alpha));
    }
    Some((Some(cand), alpha))
}

impl SemiLfm {
    /// Coordinates for extrapolation: the emission's ([`LfmEmission::push_coords`]), then `π`,
    /// `A` (row by row) and the durations (state by state).
    fn coords(&self) -> Vec<f64> {
        let mut x = Vec::with_capacity(self.emission.n_coords());
        self.emission.push_coords(&mut x);
        let probs = self
            .initial
            .iter()
            .chain(self.transition.iter().flatten())
            .chain(self.durations.pmf.iter().flatten());
        x.extend(probs);
        x
    }

    /// The ranges of [`SemiLfm::coords`] after the emission's that are one probability vector.
    fn probability_blocks(&self) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut at = 0;
        for m in std::iter::once(self.initial.len())
            .chain(self.transition.iter().map(Vec::len))
            .chain(self.durations.pmf.iter().map(Vec::len))
        {
            out.push((at, at + m));
            at += m;
        }
        out
    }

    /// The objective EM increases (model units) at log-likelihood `ll`: plus the log prior of
    /// the LFM parameters and the Dirichlet pseudo-counts' log-densities.
    fn objective(&self, ll: f64, options: &SemiFitOptions) -> f64 {
        // c·Σ ln p (0 without a pseudo-count, where a probability may be exactly 0: 0·ln 0 is
        // 0 here, not NaN)
        let dirichlet = |c: f64, p: &mut dyn Iterator<Item = &f64>| -> f64 {
            if c > 0.0 {
                c * p.map(|x| x.ln()).sum::<f64>()
            } else {
                0.0
            }
        };
        ll + dirichlet(
            options.pseudo_count,
            &mut self.initial.iter().chain(self.transition.iter().flatten()),
        ) + self.emission.log_prior()
            + dirichlet(
                options.duration_pseudo_count,
                &mut self.durations.pmf.iter().flatten(),
            )
    }

    fn log_initial(&self) -> Vec<f64> {
        self.initial.iter().map(|p| p.ln()).collect()
    }

    fn log_transition(&self) -> RowMatrix {
        let k = self.initial.len();
        RowMatrix::from_vec(
            k,
            k,
            self.transition.iter().flatten().map(|p| p.ln()).collect(),
        )
        .expect("shape")
    }

    /// The log-density of every possible segment of `t` (model units) under every state.
    ///
    /// A segment with missing values (`NaN`) has the exact marginal density of what it
    /// observes (`crate::missing`), from one factor per start frame and state for all its
    /// lengths (leading blocks).
    ///
    /// # Errors
    /// A trajectory of the wrong width or shorter than the shortest segment.
    pub fn segment_table(&self, t: &Trajectory) -> Result<SegmentTable, LfmError> {
        let em = &self.emission;
        let (d, smax) = (em.n_outputs(), em.segment_len());
        crate::model::check_trajectories(std::slice::from_ref(t), d, self.durations.min)?;
        let holes = Holes::of(t);
        let (min, max) = (self.durations.min, self.durations.max);
        debug_assert_eq!(max, smax);
        let n_frames = t.n_frames();
        let mut table = SegmentTable::new(n_frames, em.n_states(), min, max)?;
        let z_all = windows(t, smax);
        for k in 0..em.n_states() {
            let l = em.factor(k).factor();
            let mut z = z_all.clone();
            solve_lower_triangular_in_place(l.as_ref(), z.as_mut(), faer::Par::Seq);
            let lead = match em.first_point() {
                FirstPoint::Condition => {
                    em.factor(k).log_det_leading(d) * 0.5 + 0.5 * d as f64 * LN_2PI
                }
                FirstPoint::Joint => 0.0,
            };
            let start = em.states()[k]
                .start
                .as_ref()
                .map(|st| st.log_density(t.frame(0)));
            for b in 0..n_frames {
                let avail = smax.min(n_frames - b);
                if avail < min {
                    break;
                }
                // the first-sample term, and the learned start for a segment at frame 0
                let lead_b = lead + if b == 0 { start.unwrap_or(0.0) } else { 0.0 };
                // the lengths whose frames are all observed, then those with missing values
                let complete = holes.complete_frames(b, avail);
                if complete < avail {
                    let obs = SegmentObs::of_window(t, b, avail, &holes.steps);
                    let p = Prefixes::new(&obs, em.kmat(k).as_ref(), d, avail)?;
                    for frames in (complete + 1).max(min)..=avail {
                        table.set(b, frames, k, p.log_density(frames) + lead_b);
                    }
                }
                let (mut q, mut logdet) = (0.0, 0.0);
                for f in 0..complete {
                    for o in 0..d {
                        let i = f * d + o;
                        q += z[(i, b)] * z[(i, b)];
                        logdet += l[(i, i)].ln();
                    }
                    let frames = f + 1;
                    if frames >= min {
                        let n = (frames * d) as f64;
                        table.set(b, frames, k, -0.5 * q - logdet - 0.5 * n * LN_2PI + lead_b);
                    }
                }
            }
        }
        Ok(table)
    }

    /// `log p(Y)` (model units) and the last frame the segmentations cover.
    ///
    /// # Errors
    /// As [`SemiLfm::segment_table`], and the engine's errors.
    pub fn score(&self, t: &Trajectory) -> Result<(f64, usize), LfmError> {
        let table = self.segment_table(t)?;
        Ok(hmm::semi::semi_log_likelihood(
            &self.log_initial(),
            &self.log_transition(),
            &self.durations.log_matrix(),
            &table,
        )?)
    }

    /// The most probable segmentation of `t` (model units).
    ///
    /// # Errors
    /// As [`SemiLfm::score`].
    pub fn segment(&self, t: &Trajectory) -> Result<hmm::semi::SemiPath, LfmError> {
        let table = self.segment_table(t)?;
        Ok(semi_viterbi(
            &self.log_initial(),
            &self.log_transition(),
            &self.durations.log_matrix(),
            &table,
        )?)
    }

    /// Posteriors of `t`'s segments (model units).
    ///
    /// # Errors
    /// As [`SemiLfm::score`].
    pub fn posteriors(&self, t: &Trajectory) -> Result<SemiPosteriors, LfmError> {
        let table = self.segment_table(t)?;
        Ok(semi_forward_backward(
            &self.log_initial(),
            &self.log_transition(),
            &self.durations.log_matrix(),
            &table,
        )?)
    }

    /// Samples `n_segments` segments: states from `π` and `A`, durations from the states'
    /// distributions, each segment the first `d` frames of a draw of its state's `max`-frame
    /// segment given the previous segment's last frame. Returns the trajectory and its
    /// segments. Deterministic given `seed`.
    ///
    /// # Errors
    /// The emission's sampling errors.
    pub fn sample(
        &self,
        n_segments: usize,
        seed: u64,
    ) -> Result<(Trajectory, Vec<hmm::semi::Segment>), LfmError> {
        use hmm::Emission;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let d = self.emission.n_outputs();
        let draw = |p: &[f64], rng: &mut rand_chacha::ChaCha8Rng| -> usize {
            let u: f64 = rng.random();
            let mut acc = 0.0;
            for (i, &x) in p.iter().enumerate() {
                acc += x;
                if u < acc {
                    return i;
                }
            }
            p.len() - 1
        };
        let mut data: Vec<f64> = Vec::new();
        let mut segments = Vec::new();
        let mut prev: Option<Vec<f64>> = None;
        let mut state = draw(&self.initial, &mut rng);
        let mut start = 0;
        for n in 0..n_segments {
            if n > 0 {
                state = draw(&self.transition[state], &mut rng);
            }
            let frames = self.durations.min + draw(&self.durations.pmf[state], &mut rng);
            let seg = self.emission.sample(state, prev.as_ref(), &mut rng)?;
            let seg: Vec<f64> = seg[..frames * d].to_vec();
            let skip = if n == 0 { 0 } else { d };
            data.extend_from_slice(&seg[skip..]);
            segments.push(hmm::semi::Segment {
                start,
                frames,
                state,
            });
            start += frames - 1;
            prev = Some(seg);
        }
        Ok((Trajectory::new(d, data)?, segments))
    }

    /// Fits by EM (module documentation) from `options.n_init` restarts, keeping the best.
    /// With more than one restart, every restart first runs its start and one evaluation over
    /// segmentations, the [`SemiFitOptions::screen_keep`] best there run
    /// [`SemiFitOptions::screen_iter`] EM iterations, and only the one with the highest
    /// objective then goes on to convergence (module documentation, *Screening*); the first
    /// two rounds run their restarts in parallel ([`hmm::relay::run`]).
    /// `observer` sees every evaluation, of the fixed-length start too
    /// ([`SemiFitOptions::fixed_start`]), and returns `true` to stop (the best model so far
    /// is returned).
    ///
    /// # Errors
    /// Initialisation and engine errors.
    pub fn fit(
        trajectories: &[Trajectory],
        options: &SemiFitOptions,
        observer: &mut dyn FnMut(&SemiProgress) -> bool,
    ) -> Result<(Self, SemiFitReport), LfmError> {
        let n = options.n_init.max(1);
        let screening = n > 1 && options.screen_iter < options.max_iter;
        // round one, every restart in parallel: its start and, when screening, its first
        // evaluation over segmentations only; without screening, the whole fit
        let first_limit = if screening { 0 } else { options.max_iter };
        let halt = AtomicBool::new(false);
        let slots = hmm::relay::run(n, &halt, observer, |restart, report| {
            let run = Run::begin(trajectories, options, restart, report).and_then(|mut run| {
                run.advance(trajectories, options, first_limit, report)?;
                Ok(run)
            });
            if run.is_err() {
                halt.store(true, Ordering::Relaxed);
            }
            run
        });
        let mut runs: Vec<Run> = Vec::with_capacity(n);
        // in restart order, up to the first that did not start because of a stop (as the
        // engine's restarts)
        for run in slots.into_iter().map_while(|s| s) {
            runs.push(run?);
        }
        if runs.is_empty() {
            // every restart was kept from starting by a stop: the first one's first
            // evaluation is the result
            let mut run = Run::begin(trajectories, options, 0, &mut |_| true)?;
            run.advance(trajectories, options, 0, &mut |_| true)?;
            runs.push(run);
        }
        let mut stopped = runs.iter().any(|r| r.stopped);
        // the restarts from the highest objective down, ties to the earliest
        let ranked = |runs: &[Run]| {
            let mut order: Vec<usize> = (0..runs.len()).collect();
            order.sort_by(|&i, &j| {
                runs[j]
                    .last_objective()
                    .total_cmp(&runs[i].last_objective())
                    .then(i.cmp(&j))
            });
            order
        };
        let mut b = ranked(&runs)[0];
        if screening && !stopped {
            // round two, in parallel: the best `screen_keep` by their first evaluation run
            // the screening iterations; the others are left where they are
            let mut kept = ranked(&runs);
            kept.truncate(options.screen_keep.max(1));
            if kept.len() > 1 {
                let screen = options.screen_iter.min(options.max_iter);
                let cells: Vec<Mutex<&mut Run>> = runs
                    .iter_mut()
                    .enumerate()
                    .filter(|(i, _)| kept.contains(i))
                    .map(|(_, r)| Mutex::new(r))
                    .collect();
                let done = hmm::relay::run(cells.len(), &halt, observer, |i, report| {
                    let mut run = cells[i].lock().unwrap_or_else(PoisonError::into_inner);
                    let done = run.advance(trajectories, options, screen, report);
                    if done.is_err() {
                        halt.store(true, Ordering::Relaxed);
                    }
                    done
                });
                drop(cells);
                for d in done.into_iter().flatten() {
                    d?;
                }
                stopped = runs.iter().any(|r| r.stopped);
                for &i in &kept {
                    if runs[i].last_objective() > runs[b].last_objective() {
                        b = i;
                    }
                }
            }
            if !stopped {
                // round three: the screening's best goes on and is kept (EM is monotone, so
                // it stays the best)
                runs[b].advance(trajectories, options, options.max_iter, observer)?;
                stopped = runs[b].stopped;
                for (i, r) in runs.iter_mut().enumerate() {
                    if i != b {
                        r.screened = !r.converged;
                        r.pending = None;
                    }
                }
            }
        }
        let restarts = runs
            .iter()
            .map(|r| SemiRestart {
                objective: r.last_objective(),
                iterations: r.iterations,
                converged: r.converged,
                // a stop during the screening also ends the restarts paused by it
                stopped: r.stopped || (stopped && !r.converged && !r.screened),
                screened: r.screened,
                state_weights: r.state_weights.clone(),
                extrapolations: r.extrapolations,
            })
            .collect();
        let run = runs.swap_remove(b);
        let (mut m, mut rep) = run.finish();
        // the model keeps the M-step settings it was asked for, not their resolution for this
        // fit (`Run::begin`), so a fit continued from it resolves them afresh
        m.emission = m.emission.with_m_step(options.init.m_step);
        rep.restarts = restarts;
        rep.stopped = stopped;
        Ok((m, rep))
    }

    /// One E-step over every trajectory (in parallel, reduced in order): the log-likelihood
    /// and the expected statistics.
    fn e_step(
        &self,
        trajectories: &[Trajectory],
        classes: &[usize],
    ) -> Result<(f64, SemiStats), LfmError> {
        let parts: Vec<Result<(f64, SemiStats), LfmError>> = trajectories
            .par_iter()
            .map(|t| {
                let post = self.posteriors(t)?;
                let mut st = SemiStats::new(self, classes);
                st.add(self, t, &post)?;
                Ok((post.log_likelihood, st))
            })
            .collect();
        let mut total = 0.0;
        let mut stats = SemiStats::new(self, classes);
        for p in parts {
            let (ll, st) = p?;
            total += ll;
            stats.merge(st);
        }
        stats.finish(self);
        Ok((total, stats))
    }

    /// One M-step (the `iteration`-th); solver failures go to `warnings`.
    fn m_step(
        &mut self,
        stats: &SemiStats,
        pseudo: f64,
        pi_pseudo: f64,
        iteration: usize,
        warnings: &mut Vec<hmm::FitWarning>,
    ) -> Result<(), LfmError> {
        let k = self.initial.len();
        let norm = |v: &[f64]| -> Vec<f64> {
            let s: f64 = v.iter().sum();
            if s > 0.0 {
                v.iter().map(|x| x / s).collect()
            } else {
                vec![1.0 / v.len() as f64; v.len()]
            }
        };
        let plus = |v: &[f64]| -> Vec<f64> { v.iter().map(|x| x + pi_pseudo).collect() };
        self.initial = norm(&plus(&stats.initial));
        for j in 0..k {
            self.transition[j] = norm(&plus(&stats.transitions[j]));
        }
        for s in 0..k {
            let counts: Vec<f64> = stats.durations[s].iter().map(|c| c + pseudo).collect();
            self.durations.pmf[s] = norm(&counts);
        }
        let steps: Vec<Result<MStep<_>, LfmError>> = (0..k)
            .into_par_iter()
            .map(|s| self.emission.m_step_state(s, &stats.lfm))
            .collect();
        for (s, step) in steps.into_iter().enumerate() {
            match step? {
                MStep::Update(p) => self.emission.set_state(s, p)?,
                MStep::SolverFailed { params, reason } => {
                    warnings.push(hmm::FitWarning::MStepSolverFailed {
                        iteration,
                        state: s,
                        moved: params.is_some(),
                        reason,
                    });
                    if let Some(p) = params {
                        self.emission.set_state(s, p)?;
                    }
                }
                MStep::Keep => {}
            }
        }
        Ok(())
    }
}

/// One restart of a variable-length fit, resumable: [`SemiLfm::fit`] screens every restart
/// for a few iterations and then lets the best go on exactly as if it had not paused.
struct Run {
    model: SemiLfm,
    restart: usize,
    history: Vec<f64>,
    objective: Vec<f64>,
    converged: bool,
    stopped: bool,
    /// Left after the screening iterations (another restart went on).
    screened: bool,
    iterations: usize,
    warnings: Vec<hmm::FitWarning>,
    state_weights: Vec<f64>,
    /// The coordinates before the M-steps of the current extrapolation cycle.
    anchors: Vec<Vec<f64>>,
    bound: hmm::accel::StepBound,
    extrapolations: usize,
    /// The statistics of the last E-step when its M-step is still to come.
    pending: Option<SemiStats>,
}

impl Run {
    /// A restart's model before EM over segmentations: its fixed-length start
    /// ([`SemiFitOptions::fixed_start`]) or clusters, `π` and `A` uniform, every duration
    /// equally likely.
    fn begin(
        trajectories: &[Trajectory],
        options: &SemiFitOptions,
        restart: usize,
        observer: &mut dyn FnMut(&SemiProgress) -> bool,
    ) -> Result<Self, LfmError> {
        let k = options.n_states;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            options.seed.wrapping_add(0x5EED * restart as u64),
        );
        let refs: Vec<&Trajectory> = trajectories.iter().collect();
        // scales and priors come from the longest segments: the trajectories that hold one
        let long: Vec<&Trajectory> = trajectories
            .iter()
            .filter(|t| t.n_frames() >= options.max)
            .collect();
        if long.is_empty() {
            return Err(LfmError::InvalidSpec {
                what: "option",
                item: format!("segment lengths {}:{}", options.min, options.max),
                reason: format!(
                    "no trajectory holds a segment of {} frames (the longest has {}); a \
                     variable-length fit starts from the longest segments",
                    options.max,
                    trajectories
                        .iter()
                        .map(Trajectory::n_frames)
                        .max()
                        .unwrap_or(0)
                ),
            });
        }
        // the longest grid's emission gives the scales, priors and constraints; its states
        // are replaced below when segments vary, so they need no clustering there
        // EM over segmentations preconditions its M-steps as a fit of this kind does
        // (`Precondition::resolve`); the fixed-length start below as a fixed-length fit
        let mut long_init = options.init.clone();
        long_init.m_step.precondition = long_init
            .m_step
            .precondition
            .resolve(options.min < options.max);
        if options.min < options.max {
            long_init.strategy = crate::emission::InitStrategy::Random;
        }
        let mut emission = LfmEmission::initialize(&long_init, &long, k, &mut rng)?;
        // the states start from the shortest segments (a longest window spans several
        // segments of different states): a fixed-length fit on them, or their clusters;
        // priors and constraints stay the longest grid's
        let mut stopped = false;
        let mut start_warnings = Vec::new();
        if options.min < options.max {
            let mut short = options.init.clone();
            short.m_step.precondition = short.m_step.precondition.resolve(false);
            short.sample_locations.truncate(options.min);
            short.sensitivity_units = Some(emission.sensitivity_units().to_vec());
            let start = match options.fixed_start {
                Some(fs) => {
                    let fitter = hmm::BaumWelchParams::new()
                        .max_iter(options.max_iter)
                        .tol(fs.tol)
                        .n_init(1)
                        .seed(rng.random::<u64>())
                        .pseudo_count(options.pseudo_count)
                        .repair_share(fs.repair_share)
                        .max_repairs(fs.max_repairs)
                        .split_trials(fs.split_trials)
                        .build()?;
                    let (hmm, _) =
                        fitter.fit_from_data::<LfmEmission, _, _, _>(&short, k, &refs, |p| {
                            let stop = observer(&SemiProgress {
                                stage: SemiStage::FixedStart,
                                restart,
                                iteration: p.iteration,
                                log_likelihood: p.log_likelihood,
                                objective: p.objective,
                            });
                            stopped |= stop;
                            if stop {
                                std::ops::ControlFlow::Break(())
                            } else {
                                std::ops::ControlFlow::Continue(())
                            }
                        })?;
                    hmm.into_parts().2
                }
                None => {
                    let mut start = LfmEmission::initialize(&short, &refs, k, &mut rng)?;
                    for s in 0..k {
                        let mut st = start.states()[s].clone();
                        st.start.clone_from(&emission.states()[s].start);
                        start.set_state(s, st)?;
                    }
                    start
                }
            };
            for s in 0..k {
                // A state fitted on the shortest segments may not give a covariance that
                // factors over the longest (its variance grown by orders of magnitude over the
                // noise floor along the window): it keeps its random start instead.
                if let Err(e) = emission.set_state(s, start.states()[s].clone()) {
                    start_warnings.push(hmm::FitWarning::MStepSolverFailed {
                        iteration: 0,
                        state: s,
                        moved: false,
                        reason: format!(
                            "its fixed-length start on {}-frame segments does not give a valid \
                             covariance over {} frames ({e}); it starts from random parameters",
                            options.min, options.max
                        ),
                    });
                }
            }
        }
        let model = SemiLfm {
            initial: vec![1.0 / k as f64; k],
            transition: vec![vec![1.0 / k as f64; k]; k],
            durations: Durations::uniform(k, options.min, options.max)?,
            emission,
        };
        Ok(Self {
            model,
            restart,
            history: Vec::new(),
            objective: Vec::new(),
            converged: false,
            stopped,
            screened: false,
            iterations: 0,
            warnings: start_warnings,
            state_weights: Vec::new(),
            anchors: Vec::new(),
            bound: hmm::accel::StepBound::new(),
            extrapolations: 0,
            pending: None,
        })
    }

    fn last_objective(&self) -> f64 {
        self.objective.last().copied().unwrap_or(f64::NEG_INFINITY)
    }

    /// EM until convergence, a stop or `limit` M-steps in all.
    fn advance(
        &mut self,
        trajectories: &[Trajectory],
        options: &SemiFitOptions,
        limit: usize,
        observer: &mut dyn FnMut(&SemiProgress) -> bool,
    ) -> Result<(), LfmError> {
        let restart = self.restart;
        loop {
            if self.pending.is_none() {
                let durations = &self.model.durations;
                let classes = length_classes(durations.min, durations.max, options.class_ratio);
                let (mut ll, mut stats) = self.model.e_step(trajectories, &classes)?;
                let mut obj = self.model.objective(ll, options);
                if options.accelerate && self.anchors.len() == 2 && obj.is_finite() {
                    // SQUAREM (module documentation, *Acceleration*): θ₀, θ₁ = M(θ₀),
                    // θ₂ = M(θ₁) = the model
                    let (alpha, accepted) = match extrapolate(
                        &self.anchors[0],
                        &self.anchors[1],
                        &self.model,
                        self.bound.get(),
                    ) {
                        None => (None, true),
                        Some((cand, alpha)) => {
                            // an extrapolated model that is not valid or cannot be evaluated
                            // is rejected
                            let taken = cand.and_then(|cand| {
                                let (l, st) = cand.e_step(trajectories, &classes).ok()?;
                                let o = cand.objective(l, options);
                                (o.is_finite() && o > obj).then_some((cand, l, st, o))
                            });
                            let accepted = taken.is_some();
                            if let Some((mut cand, l, st, o)) = taken {
                                cand.emission.adopt_m_step_memory(&mut self.model.emission);
                                (self.model, ll, stats, obj) = (cand, l, st, o);
                                self.extrapolations += 1;
                            }
                            (Some(alpha), accepted)
                        }
                    };
                    self.bound.update(alpha, accepted);
                    self.anchors.clear();
                }
                self.state_weights = stats.lfm.weights.clone();
                if !obj.is_finite() {
                    return Err(LfmError::NonFiniteObjective {
                        restart,
                        iteration: self.iterations,
                        log_likelihood: ll,
                        log_prior: obj - ll,
                    });
                }
                self.history.push(ll);
                let last = self.objective.last().copied();
                self.objective.push(obj);
                self.pending = Some(stats);
                // stopped in the fixed-length start: this first evaluation is the result
                if self.stopped
                    || observer(&SemiProgress {
                        stage: SemiStage::Em,
                        restart,
                        iteration: self.iterations,
                        log_likelihood: ll,
                        objective: obj,
                    })
                {
                    self.stopped = true;
                }
                if let Some(last) = last.filter(|_| !self.stopped) {
                    let rel = (obj - last) / f64::abs(last).max(1e-300);
                    if rel.abs() < options.tol {
                        self.converged = true;
                    }
                }
            }
            if self.stopped || self.converged || self.iterations >= limit {
                return Ok(());
            }
            let stats = self.pending.take().expect("an E-step's statistics");
            if options.accelerate {
                self.anchors.push(self.model.coords());
            }
            self.model.m_step(
                &stats,
                options.duration_pseudo_count,
                options.pseudo_count,
                self.iterations + 1,
                &mut self.warnings,
            )?;
            self.iterations += 1;
        }
    }

    fn finish(self) -> (SemiLfm, SemiFitReport) {
        (
            self.model,
            SemiFitReport {
                history: self.history,
                objective: self.objective,
                iterations: self.iterations,
                converged: self.converged,
                restart: self.restart,
                restarts: Vec::new(),
                stopped: self.stopped,
                state_weights: self.state_weights,
                warnings: self.warnings,
                extrapolations: self.extrapolations,
            },
        )
    }
}

/// The last frame `≤ n_frames − 1` that a segmentation of `n_frames` frames into segments of
/// `min … max` frames can end on (0 when none can).
pub fn last_reachable_frame(n_frames: usize, min: usize, max: usize) -> usize {
    let mut reach = vec![false; n_frames.max(1)];
    reach[0] = true;
    for e in 1..n_frames {
        reach[e] = (min..=max).any(|d| e + 1 >= d && reach[e + 1 - d]);
    }
    (1..n_frames).rev().find(|&e| reach[e]).unwrap_or(0)
}

/// The residuals of every window of `smax` frames starting at each frame of `t` (columns;
/// zero past the end of the trajectory), time-major.
fn windows(t: &Trajectory, smax: usize) -> Mat<f64> {
    let d = t.n_outputs();
    let n_frames = t.n_frames();
    Mat::from_fn(smax * d, n_frames, |row, b| {
        let (f, o) = (row / d, row % d);
        if b + f < n_frames {
            t.frame(b + f)[o] - t.frame(b)[o]
        } else {
            0.0
        }
    })
}

/// The values a segmentation of `t` up to frame `end` covers: every observed value of frames
/// `1…end` (each is predicted once, by the segment that ends at or passes it), the observed
/// values of frame 0 with a learned start, less one per output missing at frame 0 and observed
/// later (its first observed value is the reference its differences are measured from;
/// `crate::missing`). The same for every segmentation.
pub(crate) fn value_count(t: &Trajectory, end: usize, has_start: bool) -> usize {
    let d = t.n_outputs();
    let observed = |f: usize| t.frame(f).iter().filter(|y| !y.is_nan()).count();
    let mut n: usize = (1..=end).map(observed).sum();
    if has_start {
        n += observed(0);
    }
    let references = (0..d)
        .filter(|&o| t.frame(0)[o].is_nan() && (1..=end).any(|f| !t.frame(f)[o].is_nan()))
        .count();
    n - references
}

/// Segments with missing values whose posterior probability is at most this are left out of
/// the expected statistics (each costs a triangular solve of its window; together they weigh
/// at most `1e-10` per start frame, state and length, far below the tolerance of EM).
const HOLED_WEIGHT_FLOOR: f64 = 1e-10;

/// One state's share of the statistics of one sequence ([`SemiStats::add`]).
struct StatePart {
    holed: Option<(f64, Mat<f64>)>,
    /// Per length class, its windows' `M − diag(c)` (lower triangle) and weight.
    windows: Vec<Option<(Mat<f64>, f64)>>,
}

/// Expected statistics of an explicit-duration E-step.
struct SemiStats {
    initial: Vec<f64>,
    transitions: Vec<Vec<f64>>,
    durations: Vec<Vec<f64>>,
    lfm: LfmStats,
    /// The longest length of each length class, ascending ([`length_classes`]).
    classes: Vec<usize>,
    /// Per state and length class, the class's windows' `M − diag(c)` summed over sequences
    /// (lower triangle, `classes[c]·D` rows; empty until a window adds to it) and their
    /// weight: [`SemiStats::finish`] turns them into `L (M − diag(c)) Lᵀ + N K` on the class's
    /// leading block, once per state however many sequences there are.
    windows: Vec<Vec<(Mat<f64>, f64)>>,
}

impl SemiStats {
    fn new(m: &SemiLfm, classes: &[usize]) -> Self {
        let k = m.initial.len();
        let w = m.durations.max - m.durations.min + 1;
        Self {
            initial: vec![0.0; k],
            transitions: vec![vec![0.0; k]; k],
            durations: vec![vec![0.0; w]; k],
            lfm: m.emission.new_stats(),
            classes: classes.to_vec(),
            windows: vec![vec![(Mat::zeros(0, 0), 0.0); classes.len()]; k],
        }
    }

    /// Adds the complete windows' scatter to the LFM statistics (module documentation:
    /// `Σ_k = L (M − diag(c)) Lᵀ + N_k K`); call once, after the last [`SemiStats::merge`].
    fn finish(&mut self, m: &SemiLfm) {
        let em = &m.emission;
        let n_classes = self.classes.len();
        let windows: Vec<(usize, usize, Mat<f64>, f64)> = std::mem::take(&mut self.windows)
            .into_iter()
            .enumerate()
            .flat_map(|(s, per)| {
                per.into_iter()
                    .enumerate()
                    .map(move |(c, (mm, w))| (s, c, mm, w))
            })
            .collect();
        // (state, class, weight, scatter), in order
        let scatters: Vec<(usize, usize, f64, Mat<f64>)> = windows
            .into_par_iter()
            .filter(|w| w.3 > 0.0)
            .map(|(s, c, mut mm, weight)| {
                let scatter = Self::window_scatter(em, s, &mut mm, weight);
                (s, c, weight, scatter)
            })
            .collect();
        for (s, c, weight, scatter) in scatters {
            if c + 1 == n_classes {
                self.lfm.scatter[s] += &scatter;
            } else {
                self.lfm.blocks[s].push(BlockStats {
                    rows: scatter.nrows(),
                    weight,
                    scatter,
                });
            }
        }
        self.windows = vec![vec![(Mat::zeros(0, 0), 0.0); n_classes]; em.n_states()];
    }

    /// `L (M − diag(c)) Lᵀ + N K` of state `s` from the lower triangle of `mm`, on the leading
    /// block of `mm`'s size.
    fn window_scatter(em: &LfmEmission, s: usize, mm: &mut Mat<f64>, weight: f64) -> Mat<f64> {
        let n = mm.nrows();
        for i in 0..n {
            for j in 0..i {
                mm[(j, i)] = mm[(i, j)];
            }
        }
        let l = em.factor(s).factor().submatrix(0, 0, n, n);
        let mut scatter = l * &*mm * l.transpose();
        let kyy = em.kmat(s).submatrix(0, 0, n, n);
        for i in 0..n {
            for j in 0..n {
                scatter[(i, j)] += weight * kyy[(i, j)];
            }
        }
        for i in 0..n {
            for j in 0..i {
                let v = 0.5 * (scatter[(i, j)] + scatter[(j, i)]);
                scatter[(i, j)] = v;
                scatter[(j, i)] = v;
            }
        }
        scatter
    }

    fn merge(&mut self, other: SemiStats) {
        let k = self.initial.len();
        for s in 0..k {
            self.initial[s] += other.initial[s];
            for j in 0..k {
                self.transitions[s][j] += other.transitions[s][j];
            }
            for (a, b) in self.durations[s].iter_mut().zip(&other.durations[s]) {
                *a += b;
            }
            self.lfm.weights[s] += other.lfm.weights[s];
            self.lfm.scatter[s] += &other.lfm.scatter[s];
            // (the blocks are made by `finish`, after the last merge)
            debug_assert!(self.lfm.blocks[s].is_empty() && other.lfm.blocks[s].is_empty());
            let (w, s1, s2) = &mut self.lfm.start[s];
            let (pw, p1, p2) = &other.lfm.start[s];
            *w += pw;
            for o in 0..s1.len() {
                s1[o] += p1[o];
                s2[o] += p2[o];
            }
            for (acc, part) in self.windows[s].iter_mut().zip(&other.windows[s]) {
                let (mm, weight) = acc;
                let (om, ow) = part;
                if *ow > 0.0 {
                    if *weight == 0.0 {
                        *mm = om.clone();
                    } else {
                        *mm += om;
                    }
                    *weight += ow;
                }
            }
        }
    }

    fn add(&mut self, m: &SemiLfm, t: &Trajectory, post: &SemiPosteriors) -> Result<(), LfmError> {
        let em = &m.emission;
        let k = em.n_states();
        let smax = em.segment_len();
        for s in 0..k {
            self.initial[s] += post.initial[s];
            for j in 0..k {
                self.transitions[s][j] += post.transitions.row(s)[j];
            }
            for (a, b) in self.durations[s].iter_mut().zip(post.durations.row(s)) {
                *a += b;
            }
        }
        let z_all = windows(t, smax);
        let holes = Holes::of(t);
        // the states in parallel (each its own solve and product), added in order
        let parts: Vec<Result<StatePart, LfmError>> = (0..k)
            .into_par_iter()
            .map(|s| Self::state_part(m, t, post, s, &z_all, &holes, &self.classes))
            .collect();
        for (s, part) in parts.into_iter().enumerate() {
            let part = part?;
            if let Some((w, scatter)) = part.holed {
                self.lfm.weights[s] += w;
                self.lfm.scatter[s] += &scatter;
            }
            self.add_start(em, s, t, post.initial[s]);
            for (c, window) in part.windows.into_iter().enumerate() {
                if let Some((mm, weight)) = window {
                    let (acc, total) = &mut self.windows[s][c];
                    if *total == 0.0 {
                        *acc = mm;
                    } else {
                        *acc += &mm;
                    }
                    *total += weight;
                    self.lfm.weights[s] += weight;
                }
            }
        }
        Ok(())
    }

    /// State `s`'s share of [`SemiStats::add`]: the expected scatter of its segments with
    /// missing values (weight, scatter) and, per length class, its complete windows'
    /// `M − diag(c)` (lower triangle) with their weight.
    fn state_part(
        m: &SemiLfm,
        t: &Trajectory,
        post: &SemiPosteriors,
        s: usize,
        z_all: &Mat<f64>,
        holes: &Holes,
        classes: &[usize],
    ) -> Result<StatePart, LfmError> {
        let em = &m.emission;
        let (d, smax, min) = (em.n_outputs(), em.segment_len(), m.durations.min);
        let n = smax * d;
        let n_frames = t.n_frames();
        let l = em.factor(s).factor();
        // segments with missing values: their expected scatter given what they observe
        let mut holed = Expected::new(n);
        let mut z = z_all.clone();
        solve_lower_triangular_in_place(l.as_ref(), z.as_mut(), faer::Par::Seq);
        // entries from a window's first missing frame on are not used by any complete
        // length (z_i depends on the window's entries up to i only); zero them, or their
        // NaN would reach every entry of the products below (0 · NaN is NaN)
        if t.n_missing() > 0 {
            for b in 0..n_frames {
                let from = holes.complete_frames(b, smax.min(n_frames - b)) * d;
                for i in from..n {
                    z[(i, b)] = 0.0;
                }
            }
        }
        // per length class, τ_b(f) per entry (the class's segments only) and the columns of
        // Z scaled by it, on the class's leading rows
        let n_classes = classes.len();
        let mut zt: Vec<Mat<f64>> = classes
            .iter()
            .map(|&top| Mat::<f64>::zeros(top * d, n_frames))
            .collect();
        let mut c = vec![vec![0.0; n]; n_classes];
        let mut weight = vec![0.0; n_classes];
        let mut taus = vec![vec![0.0; smax]; n_classes];
        for b in 0..n_frames {
            let avail = smax.min(n_frames - b);
            let complete = holes.complete_frames(b, avail);
            if complete < avail && avail >= min {
                let weights: Vec<(usize, f64)> = ((complete + 1).max(min)..=avail)
                    .map(|frames| (frames, post.segments.get(b, frames, s).max(0.0)))
                    .filter(|x| x.1 > HOLED_WEIGHT_FLOOR)
                    .collect();
                if !weights.is_empty() {
                    let obs = SegmentObs::of_window(t, b, avail, &holes.steps);
                    let p = Prefixes::new(&obs, em.kmat(s).as_ref(), d, avail)?;
                    holed.add_prefixes(&p, &weights);
                }
            }
            for (ci, &top) in classes.iter().enumerate() {
                let lo = if ci == 0 { 0 } else { classes[ci - 1] };
                let taus = &mut taus[ci];
                let mut tail = 0.0;
                for f in (0..top).rev() {
                    // the class's segments of f + 1 frames or more cover frame f (the
                    // complete ones)
                    let frames = f + 1;
                    if frames > lo && frames >= min && frames <= complete {
                        tail += post.segments.get(b, frames, s).max(0.0);
                    }
                    taus[f] = tail;
                }
                if taus[0] == 0.0 {
                    continue;
                }
                weight[ci] += taus[0];
                let (zt, c) = (&mut zt[ci], &mut c[ci]);
                for i in 0..top * d {
                    let tau = taus[i / d];
                    c[i] += tau;
                    zt[(i, b)] = tau * z[(i, b)];
                }
            }
        }
        let holed =
            (holed.weight() > 0.0).then(|| (holed.weight(), holed.scatter(em.kmat(s).as_ref())));
        let windows = (0..n_classes)
            .map(|ci| {
                if weight[ci] == 0.0 {
                    return None;
                }
                let rows = classes[ci] * d;
                // M − diag(c), lower triangle (M_ij = Σ_b τ_b(f_i) z_bi z_bj for j ≤ i is
                // exact there; the upper triangle is filled in `finish`)
                let mut mm = Mat::<f64>::zeros(rows, rows);
                faer::linalg::matmul::triangular::matmul(
                    mm.as_mut(),
                    faer::linalg::matmul::triangular::BlockStructure::TriangularLower,
                    faer::Accum::Replace,
                    zt[ci].as_ref(),
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    z.as_ref().subrows(0, rows).transpose(),
                    faer::linalg::matmul::triangular::BlockStructure::Rectangular,
                    1.0,
                    faer::Par::Seq,
                );
                for i in 0..rows {
                    mm[(i, i)] -= c[ci][i];
                }
                Some((mm, weight[ci]))
            })
            .collect();
        Ok(StatePart { holed, windows })
    }

    /// The learned start's statistics of state `s` from `t`'s first frame (weight `g0`): a
    /// missing value enters with its expectation under the current start, as in the
    /// fixed-length fit.
    fn add_start(&mut self, em: &LfmEmission, s: usize, t: &Trajectory, g0: f64) {
        if let Some(st) = &em.states()[s].start {
            st.add_first_frame(t.frame(0), g0, &mut self.lfm.start[s]);
        }
    }
}

/// Where a trajectory's missing values are: the first frame with one at or after every frame,
/// and the outputs' step variances (`crate::missing`).
struct Holes {
    first_from: Vec<usize>,
    steps: Vec<f64>,
}

impl Holes {
    fn of(t: &Trajectory) -> Self {
        let n = t.n_frames();
        let mut first_from = vec![n; n + 1];
        let steps = if t.n_missing() > 0 {
            for f in (0..n).rev() {
                first_from[f] = if t.frame(f).iter().any(|y| y.is_nan()) {
                    f
                } else {
                    first_from[f + 1]
                };
            }
            crate::missing::step_variances(t)
        } else {
            Vec::new()
        };
        Self { first_from, steps }
    }

    /// How many of the `avail` frames from `b` on are complete.
    fn complete_frames(&self, b: usize, avail: usize) -> usize {
        (self.first_from[b] - b).min(avail)
    }
}

/// Draws a random model for tests and benchmarks: `SemiLfm` from an emission and durations.
#[doc(hidden)]
pub fn with_emission(emission: LfmEmission, durations: Durations) -> SemiLfm {
    let k = emission.n_states();
    SemiLfm {
        initial: vec![1.0 / k as f64; k],
        transition: vec![vec![1.0 / k as f64; k]; k],
        durations,
        emission,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emission::LfmState;
    use crate::params::{LfmParams, NoiseVar};

    /// The values of a segmentation with missing values are the fixed-length model's for any
    /// cut of the same frames (its segments' observed rows less their first samples).
    #[test]
    fn a_segmentation_covers_the_values_a_fixed_length_cut_does() {
        let nan = f64::NAN;
        let mut v: Vec<f64> = (0..26).map(|i| (i as f64 * 0.37).sin()).collect();
        for i in [0, 2, 5, 9, 16, 17] {
            v[i] = nan;
        }
        let t = Trajectory::new(2, v).unwrap();
        for start in [false, true] {
            for s in [3, 4, 5, 7, 13] {
                let n = t.n_segments(s);
                let fixed: usize =
                    crate::emission::segment_values(&t, s, FirstPoint::Condition, start)
                        .iter()
                        .sum();
                assert_eq!(
                    value_count(&t, n * (s - 1), start),
                    fixed,
                    "s = {s}, {start}"
                );
            }
        }
        // output 0 is first observed at frame 2 (its reference, no value); output 1 misses
        // frame 2
        assert_eq!(value_count(&t, 1, false), 1);
        assert_eq!(value_count(&t, 2, false), 1);
        assert_eq!(value_count(&t, 2, true), 2);
    }

    fn emission(s: usize) -> LfmEmission {
        let states = (0..2)
            .map(|k| {
                let p = LfmParams::new(
                    vec![2.0 + k as f64, 1.0],
                    vec![1.0, 2.0 + k as f64],
                    vec![vec![1.0], vec![0.5]],
                    vec![1.5],
                )
                .unwrap();
                LfmState::new(p, NoiseVar::new(vec![1e-2, 2e-2]).unwrap())
            })
            .collect();
        LfmEmission::new(
            crate::model::linspace(0.1, 2.0, s),
            FirstPoint::Condition,
            states,
        )
        .unwrap()
    }

    /// On a sequence converging linearly at one rate, `x_k = x* + c ρᵏ`, one SQUAREM step
    /// from `x₀, x₁, x₂` lands on the limit `x*` (step `α = −1/(1 − ρ)`); a coordinate that
    /// does not move keeps its value to the bit.
    #[test]
    fn squarem_lands_on_the_limit_of_a_linear_sequence() {
        let limit = with_emission(emission(5), Durations::uniform(2, 3, 5).unwrap());
        let mut m2 = limit.clone();
        let xs = limit.coords();
        let ne = limit.emission.n_coords();
        let moved: Vec<f64> = (0..ne)
            .map(|i| xs[i] + 0.05 * ((i * 7 % 5) as f64 - 2.0))
            .collect();
        m2.emission.set_coords(&moved, &vec![false; ne]).unwrap();
        m2.initial = vec![0.3, 0.7];
        m2.transition = vec![vec![0.6, 0.4], vec![0.2, 0.8]];
        m2.durations.pmf = vec![vec![0.5, 0.3, 0.2], vec![0.1, 0.1, 0.8]];
        let x2 = m2.coords();
        let rho: f64 = 0.5;
        // coordinate 2 (output 0's damper of state 0) does not move at all
        let c: Vec<f64> = (0..xs.len())
            .map(|i| {
                if i == 2 {
                    0.0
                } else {
                    (x2[i] - xs[i]) / (rho * rho)
                }
            })
            .collect();
        let x1: Vec<f64> = (0..xs.len())
            .map(|i| if i == 2 { x2[i] } else { xs[i] + c[i] * rho })
            .collect();
        let x0: Vec<f64> = (0..xs.len())
            .map(|i| if i == 2 { x2[i] } else { xs[i] + c[i] })
            .collect();
        let (got, alpha) = extrapolate(&x0, &x1, &m2, 4.0).unwrap();
        let got = got.expect("a valid model");
        assert!((alpha + 2.0).abs() < 1e-12, "{alpha}");
        let xg = got.coords();
        for i in 0..xs.len() {
            let want = if i == 2 { x2[i] } else { xs[i] };
            assert!((xg[i] - want).abs() < 1e-9, "{i}: {} against {want}", xg[i]);
        }
        assert_eq!(
            got.emission.states()[0].params.damper()[0],
            m2.emission.states()[0].params.damper()[0]
        );
        // the step is bounded: at most 1.5 here, short of the limit but along the same line
        let (short, alpha) = extrapolate(&x0, &x1, &m2, 1.5).unwrap();
        let short = short.expect("a valid model");
        assert_eq!(alpha, -1.5);
        let xh = short.coords();
        let want = x0[5] + 3.0 * (x1[5] - x0[5]) + 2.25 * (x2[5] - 2.0 * x1[5] + x0[5]);
        assert!((xh[5] - want).abs() < 1e-12);
        // no step at all when the points do not move, or when the bound is 1 (that point is x₂)
        assert!(extrapolate(&x2, &x2, &m2, 4.0).is_none());
        assert!(extrapolate(&x0, &x1, &m2, 1.0).is_none());
    }

    #[test]
    fn the_last_reachable_frame_is_found() {
        assert_eq!(last_reachable_frame(8, 5, 6), 5);
        assert_eq!(last_reachable_frame(9, 5, 6), 8);
        assert_eq!(last_reachable_frame(23, 4, 4), 21);
        assert_eq!(last_reachable_frame(30, 10, 30), 29);
        assert_eq!(last_reachable_frame(3, 5, 6), 0);
    }

    /// With one duration the windows are the segments: the expected scatter is
    /// `Σ γ r rᵀ`, as the fixed-length E-step accumulates it.
    #[test]
    fn complete_windows_give_the_fixed_length_statistics() {
        let s = 5;
        let m = with_emission(emission(s), Durations::uniform(2, s, s).unwrap());
        let (complete, _) = m.sample(6, 3).unwrap();
        // and with missing values: a segment's first frame (shared with the one before), a
        // first value, single values inside segments
        let mut v = complete.as_slice().to_vec();
        let width = complete.n_outputs();
        for (f, o) in [(0, 1), (4, 0), (6, 1), (9, 0), (13, 1), (16, 0), (16, 1)] {
            v[f * width + o] = f64::NAN;
        }
        let holed = Trajectory::new(width, v).unwrap();
        for t in [complete, holed] {
            statistics_match_the_fixed_length_ones(&m, &t, s);
        }
    }

    /// The length classes: every length its own (ratio 1), two, one.
    #[test]
    fn length_classes_fall_by_the_ratio() {
        assert_eq!(length_classes(2, 5, 1.0), vec![2, 3, 4, 5]);
        assert_eq!(length_classes(2, 5, 2.0), vec![2, 5]);
        assert_eq!(length_classes(2, 5, f64::INFINITY), vec![5]);
        assert_eq!(length_classes(5, 40, 1.5), vec![7, 11, 17, 26, 40]);
        assert_eq!(length_classes(7, 7, 1.0), vec![7]);
    }

    /// A length class's statistics are the expected scatter of its complete segments' windows
    /// of the class's longest length given the segments (Gaussian conditioning, computed here
    /// with explicit inverses): with every length its own class, the segments' own scatter.
    /// Segments with missing values are in the longest class (whose scatter is checked on the
    /// complete trajectory only); the weights count every segment.
    #[test]
    fn length_classes_give_the_conditional_expectations_of_their_windows() {
        let smax = 5;
        let m = with_emission(emission(smax), Durations::uniform(2, 2, smax).unwrap());
        let (complete, _) = m.sample(6, 3).unwrap();
        let width = complete.n_outputs();
        let mut v = complete.as_slice().to_vec();
        for (f, o) in [(4, 0), (9, 1), (13, 1), (16, 0)] {
            v[f * width + o] = f64::NAN;
        }
        let holed = Trajectory::new(width, v).unwrap();
        for t in [complete, holed] {
            let post = m.posteriors(&t).unwrap();
            let (d, n_frames) = (t.n_outputs(), t.n_frames());
            let r = windows(&t, smax);
            let observed = |b: usize, frames: usize| {
                (b..b + frames).all(|f| t.frame(f).iter().all(|y| !y.is_nan()))
            };
            for ratio in [1.0, 2.0] {
                let classes = length_classes(2, smax, ratio);
                let mut st = SemiStats::new(&m, &classes);
                st.add(&m, &t, &post).unwrap();
                st.finish(&m);
                for k in 0..2 {
                    assert_eq!(st.lfm.blocks[k].len(), classes.len() - 1);
                    let mut total = 0.0;
                    for (ci, &top) in classes.iter().enumerate() {
                        let shortest = if ci == 0 { 2 } else { classes[ci - 1] + 1 };
                        let rows = top * d;
                        let kk = m.emission.kmat(k).submatrix(0, 0, rows, rows).to_owned();
                        let mut want = Mat::<f64>::zeros(rows, rows);
                        let mut weight = 0.0;
                        for frames in shortest..=top {
                            let o = frames * d;
                            let koo = kk.submatrix(0, 0, o, o).to_owned();
                            let koo_inv = crate::gp::Cholesky::new(koo.as_ref()).unwrap().inverse();
                            let kmo = kk.submatrix(o, 0, rows - o, o).to_owned();
                            let gain = &kmo * &koo_inv;
                            let kmm = kk.submatrix(o, o, rows - o, rows - o).to_owned();
                            let cond = &kmm - &gain * kmo.transpose();
                            for b in 0..n_frames {
                                if b + frames > n_frames {
                                    continue;
                                }
                                let w = post.segments.get(b, frames, k).max(0.0);
                                if !observed(b, frames) {
                                    // (left out of the statistics at or below the floor)
                                    if w > HOLED_WEIGHT_FLOOR {
                                        total += w;
                                    }
                                    continue;
                                }
                                total += w;
                                weight += w;
                                let y = Mat::<f64>::from_fn(o, 1, |i, _| r[(i, b)]);
                                let mu = &gain * &y;
                                let x = Mat::<f64>::from_fn(rows, 1, |i, _| {
                                    if i < o { y[(i, 0)] } else { mu[(i - o, 0)] }
                                });
                                for i in 0..rows {
                                    for j in 0..rows {
                                        let mut e = x[(i, 0)] * x[(j, 0)];
                                        if i >= o && j >= o {
                                            e += cond[(i - o, j - o)];
                                        }
                                        want[(i, j)] += w * e;
                                    }
                                }
                            }
                        }
                        let got = if ci + 1 == classes.len() {
                            if t.n_missing() > 0 {
                                continue;
                            }
                            &st.lfm.scatter[k]
                        } else {
                            let b = st.lfm.blocks[k]
                                .iter()
                                .find(|b| b.rows == rows)
                                .expect("a block per class");
                            assert!(
                                (b.weight - weight).abs() < 1e-12 * weight.max(1.0),
                                "{} {weight}",
                                b.weight
                            );
                            &b.scatter
                        };
                        assert_eq!(got.nrows(), rows);
                        let scale = (0..rows).map(|i| want[(i, i)].abs()).fold(0.0, f64::max);
                        for i in 0..rows {
                            for j in 0..rows {
                                assert!(
                                    (got[(i, j)] - want[(i, j)]).abs() < 1e-10 * scale,
                                    "ratio {ratio}, state {k}, class {top}, ({i}, {j}): {} vs {}",
                                    got[(i, j)],
                                    want[(i, j)]
                                );
                            }
                        }
                    }
                    assert!(
                        (st.lfm.weights[k] - total).abs() < 1e-12 * total.max(1.0),
                        "{} {total}",
                        st.lfm.weights[k]
                    );
                }
            }
        }
    }

    fn statistics_match_the_fixed_length_ones(m: &SemiLfm, t: &Trajectory, s: usize) {
        let t = t.clone();
        let post = m.posteriors(&t).unwrap();
        let mut st = SemiStats::new(m, &[m.durations.max]);
        st.add(m, &t, &post).unwrap();
        st.finish(m);
        let n = t.n_segments(s);
        let mut gamma = RowMatrix::zeros(n, 2);
        for i in 0..n {
            for k in 0..2 {
                gamma.row_mut(i)[k] = post.segments.get(i * (s - 1), s, k);
            }
        }
        let mut fixed = m.emission.new_stats();
        m.emission
            .accumulate(&mut fixed, &t, &gamma, &RowMatrix::zeros(n, 2))
            .unwrap();
        for k in 0..2 {
            assert!((st.lfm.weights[k] - fixed.weights[k]).abs() < 1e-12);
            let (a, b) = (&st.lfm.scatter[k], &fixed.scatter[k]);
            let scale = (0..a.nrows()).map(|i| b[(i, i)].abs()).fold(0.0, f64::max);
            for i in 0..a.nrows() {
                for j in 0..a.ncols() {
                    assert!(
                        (a[(i, j)] - b[(i, j)]).abs() < 1e-10 * scale,
                        "state {k} ({i}, {j}): {} vs {}",
                        a[(i, j)],
                        b[(i, j)]
                    );
                }
            }
        }
    }
}
