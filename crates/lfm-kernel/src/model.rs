//! The HMM-LFM model: fit, segment, posteriors, score, sample, predict, and its JSON form
//! (SPEC §7). The command line and the Python wheel are thin layers over [`HmmLfm`].

use hmm::{BaumWelchParams, Hmm, Pairwise, Progress, RowMatrix};
use serde::{Deserialize, Serialize};

use crate::emission::{FirstPoint, InitStrategy, LfmEmission, LfmInit, LfmState, MStepOptions};
use crate::error::LfmError;
use crate::params::{LfmParams, NoiseVar};
use crate::trajectory::Trajectory;

/// The format tag and version of the model JSON.
pub const MODEL_FORMAT: &str = "hmmlfm-model";
/// The model JSON version this crate reads and writes.
pub const MODEL_VERSION: u32 = 1;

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

/// Options of [`HmmLfm::fit`]. The defaults reproduce the thesis' setting (S = 20,
/// χ = 0.1…5.1) and are chosen to meet the project's speed and recovery targets together.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Number of hidden states `K` (default 3).
    pub n_states: usize,
    /// Number of latent forces `Q` (default 1).
    pub n_forces: usize,
    /// Segment length `S` (default 20).
    pub segment_len: usize,
    /// First and last sample location; `χ` is `linspace(first, last, S)` (default 0.1…5.1).
    pub times: (f64, f64),
    /// First-point mode (default condition).
    pub first_point: FirstPoint,
    /// Input scaling (default max-abs).
    pub scale: Scale,
    /// Restarts from seeded initialisations; the best final likelihood is kept (default 4).
    pub n_init: usize,
    /// EM iteration limit (default 100; reaching it is not an error).
    pub max_iter: usize,
    /// Relative-improvement tolerance of EM (default 1e-6).
    pub tol: f64,
    /// Seed of every random choice (default 0).
    pub seed: u64,
    /// Initialisation strategy (default: cluster the segments, then fit each state).
    pub init: InitStrategy,
    /// M-step optimiser settings.
    pub m_step: MStepOptions,
    /// Dirichlet pseudo-count added to the counts of π and A (default 0).
    pub pseudo_count: f64,
    /// Output names (default `y0 … y{D−1}`).
    pub outputs: Option<Vec<String>>,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            n_states: 3,
            n_forces: 1,
            segment_len: 20,
            times: (0.1, 5.1),
            first_point: FirstPoint::Condition,
            scale: Scale::MaxAbs,
            n_init: 4,
            max_iter: 100,
            tol: 1e-6,
            seed: 0,
            init: InitStrategy::Cluster,
            m_step: MStepOptions::default(),
            pseudo_count: 0.0,
            outputs: None,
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
pub struct FitInfo {
    /// Final total log-likelihood (model units).
    pub log_likelihood: f64,
    /// EM iterations of the kept restart.
    pub iterations: usize,
    /// `converged` or `max_iter`.
    pub termination: String,
    /// Log-likelihood after every iteration (the first entry is the starting model).
    pub history: Vec<f64>,
    /// The seed of the fit.
    pub seed: u64,
    /// Akaike information criterion.
    pub aic: f64,
    /// Bayesian information criterion.
    pub bic: f64,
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
}

/// An HMM whose states are latent force models, with its output names and input scale.
#[derive(Debug, Clone)]
pub struct HmmLfm {
    outputs: Vec<String>,
    input_scale: f64,
    hmm: Hmm<LfmEmission>,
    fit: Option<FitInfo>,
}

fn check_trajectories(trajs: &[Trajectory], d: usize, s: usize) -> Result<(), LfmError> {
    for (index, t) in trajs.iter().enumerate() {
        if t.n_outputs() != d {
            return Err(LfmError::ShapeMismatch {
                name: "trajectory outputs",
                expected: d,
                found: t.n_outputs(),
            });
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
    /// `observer` (nothing is printed).
    ///
    /// # Errors
    /// [`LfmError::Empty`] without trajectories, [`LfmError::TooShort`] for a trajectory
    /// shorter than one segment, [`LfmError::InvalidOption`] for bad options,
    /// [`LfmError::ConstantData`], and engine errors ([`LfmError::Hmm`]). Reaching `max_iter`
    /// is not an error.
    pub fn fit(
        trajectories: &[Trajectory],
        options: &FitOptions,
        observer: impl FnMut(&Progress),
    ) -> Result<(Self, hmm::FitReport), LfmError> {
        let first = trajectories.first().ok_or(LfmError::Empty {
            name: "trajectories",
        })?;
        let d = first.n_outputs();
        if options.segment_len < 2 {
            return Err(LfmError::InvalidOption {
                name: "segment_len",
                reason: format!("{} < 2", options.segment_len),
            });
        }
        let (t0, t1) = options.times;
        if !(t0 >= 0.0 && t1 > t0 && t1.is_finite()) {
            return Err(LfmError::InvalidOption {
                name: "times",
                reason: format!("{t0}:{t1}; expected 0 <= first < last"),
            });
        }
        check_trajectories(trajectories, d, options.segment_len)?;
        let outputs = match &options.outputs {
            Some(o) if o.len() == d => o.clone(),
            Some(o) => {
                return Err(LfmError::ShapeMismatch {
                    name: "outputs",
                    expected: d,
                    found: o.len(),
                });
            }
            None => (0..d).map(|i| format!("y{i}")).collect(),
        };
        let input_scale = match options.scale {
            Scale::None => 1.0,
            Scale::Value(v) if v > 0.0 && v.is_finite() => v,
            Scale::Value(v) => {
                return Err(LfmError::InvalidOption {
                    name: "scale",
                    reason: format!("{v}; expected a positive number"),
                });
            }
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
        let init = LfmInit {
            n_forces: options.n_forces,
            sample_locations: linspace(t0, t1, options.segment_len),
            first_point: options.first_point,
            strategy: options.init,
            m_step: options.m_step,
        };
        let fitter = BaumWelchParams::new()
            .max_iter(options.max_iter)
            .tol(options.tol)
            .n_init(options.n_init)
            .seed(options.seed)
            .pseudo_count(options.pseudo_count)
            .build()?;
        let (hmm, report) = fitter.fit_from_data::<LfmEmission, _, _>(
            &init,
            options.n_states,
            &scaled,
            observer,
        )?;
        let fit = FitInfo {
            log_likelihood: report.log_likelihood,
            iterations: report.iterations,
            termination: termination_name(report.termination).to_string(),
            history: report.history.clone(),
            seed: options.seed,
            aic: report.aic,
            bic: report.bic,
        };
        Ok((
            Self {
                outputs,
                input_scale,
                hmm,
                fit: Some(fit),
            },
            report,
        ))
    }

    /// Builds a model from its parts (values in model units).
    ///
    /// # Errors
    /// Invalid probabilities or shapes ([`LfmError::Hmm`], [`LfmError::ShapeMismatch`]).
    pub fn from_parts(
        outputs: Vec<String>,
        input_scale: f64,
        initial_probs: Vec<f64>,
        transition: &[Vec<f64>],
        emission: LfmEmission,
    ) -> Result<Self, LfmError> {
        if outputs.len() != emission.n_outputs() {
            return Err(LfmError::ShapeMismatch {
                name: "outputs",
                expected: emission.n_outputs(),
                found: outputs.len(),
            });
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

    /// The same model evaluated in another first-point mode.
    pub fn with_first_point(self, first_point: FirstPoint) -> Self {
        let (pi, a, em) = self.hmm.into_parts();
        let hmm =
            Hmm::new(pi, a, em.with_first_point(first_point)).expect("same validated parameters");
        Self { hmm, ..self }
    }

    fn to_model_units(&self, t: &Trajectory) -> Result<Trajectory, LfmError> {
        let d = self.emission().n_outputs();
        check_trajectories(std::slice::from_ref(t), d, self.emission().segment_len())?;
        Ok(t.scaled(1.0 / self.input_scale))
    }

    /// The emission log-density of every segment under every state (`N × K`, model units).
    ///
    /// # Errors
    /// A trajectory of the wrong width or shorter than one segment.
    pub fn emission_log_densities(&self, t: &Trajectory) -> Result<RowMatrix, LfmError> {
        Ok(self.hmm.log_likelihoods(&self.to_model_units(t)?)?)
    }

    /// The Viterbi path: one state per segment.
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn segment(&self, t: &Trajectory) -> Result<Segmentation, LfmError> {
        let v = self.hmm.viterbi(&self.to_model_units(t)?)?;
        let s = self.emission().segment_len();
        let start_frames = (0..v.states.len())
            .map(|n| Trajectory::segment_start(n, s))
            .collect();
        Ok(Segmentation {
            states: v.states,
            log_probability: v.log_probability,
            start_frames,
        })
    }

    /// Posterior state probabilities `γ` (`N × K`).
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn posteriors(&self, t: &Trajectory) -> Result<RowMatrix, LfmError> {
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
        Ok(self.hmm.posteriors(&self.to_model_units(t)?, pairwise)?)
    }

    /// `log p(Y)` in model units (no Jacobian term for the input scale).
    ///
    /// # Errors
    /// As [`HmmLfm::emission_log_densities`].
    pub fn score(&self, t: &Trajectory) -> Result<f64, LfmError> {
        Ok(self.hmm.score(&self.to_model_units(t)?)?)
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
            return Err(LfmError::InvalidOption {
                name: "segments",
                reason: "must be at least 1".into(),
            });
        }
        let s = self.hmm.sample_seeded(n_segments, seed)?;
        Ok((s.sequence.scaled(self.input_scale), s.states))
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
        if state >= self.n_states() {
            return Err(LfmError::InvalidOption {
                name: "state",
                reason: format!("{state} >= {}", self.n_states()),
            });
        }
        if start.len() != d {
            return Err(LfmError::ShapeMismatch {
                name: "start",
                expected: d,
                found: start.len(),
            });
        }
        let chi = em.sample_locations();
        let (lo, hi) = (chi[0], chi[chi.len() - 1]);
        for (i, &t) in times.iter().enumerate() {
            if !(t >= lo && t <= hi) {
                return Err(LfmError::InvalidOption {
                    name: "times",
                    reason: format!("times[{i}] = {t} is outside [{lo}, {hi}]"),
                });
            }
        }
        let st = &em.states()[state];
        // the first sample is observed (residual 0) for every output
        let mut ot: Vec<f64> = vec![lo; d];
        let mut oo: Vec<usize> = (0..d).collect();
        let mut oy: Vec<f64> = vec![0.0; d];
        for &(t, o, y) in observed {
            if o >= d {
                return Err(LfmError::OutputOutOfRange {
                    name: "observed",
                    index: ot.len() - d,
                    output: o,
                    n_outputs: d,
                });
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

    /// The model as SPEC §7 JSON (pretty-printed).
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
                    }
                })
                .collect(),
            fit: self.fit.clone(),
        };
        serde_json::to_string_pretty(&file).expect("a model serialises")
    }

    /// Reads SPEC §7 JSON, validating every field with messages that name it.
    ///
    /// # Errors
    /// [`LfmError::InvalidModel`] naming the field (`version`, `states[1].spring[0]`,
    /// `transition_matrix[2]`, …) and what was expected.
    pub fn from_json(s: &str) -> Result<Self, LfmError> {
        let file: ModelFile = serde_json::from_str(s).map_err(|e| LfmError::InvalidModel {
            field: "(document)".into(),
            reason: format!("not a valid model JSON: {e}"),
        })?;
        let bad = |field: String, reason: String| LfmError::InvalidModel { field, reason };
        if file.format != MODEL_FORMAT {
            return Err(bad(
                "format".into(),
                format!("{:?}; expected {MODEL_FORMAT:?}", file.format),
            ));
        }
        if file.version != MODEL_VERSION {
            return Err(bad(
                "version".into(),
                format!("{}; this build reads version {MODEL_VERSION}", file.version),
            ));
        }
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
        if file.initial_probs.len() != k {
            return Err(bad(
                "initial_probs".into(),
                format!(
                    "has {} entries, expected {k} (one per state)",
                    file.initial_probs.len()
                ),
            ));
        }
        if file.transition_matrix.len() != k {
            return Err(bad(
                "transition_matrix".into(),
                format!("has {} rows, expected {k}", file.transition_matrix.len()),
            ));
        }
        for (i, row) in file.transition_matrix.iter().enumerate() {
            if row.len() != k {
                return Err(bad(
                    format!("transition_matrix[{i}]"),
                    format!("has {} entries, expected {k}", row.len()),
                ));
            }
            for (j, &v) in row.iter().enumerate() {
                if !(0.0..=1.0).contains(&v) {
                    return Err(bad(
                        format!("transition_matrix[{i}][{j}]"),
                        format!("{v}; expected a probability in [0, 1]"),
                    ));
                }
            }
            let sum: f64 = row.iter().sum();
            if (sum - 1.0).abs() > hmm::STOCHASTIC_TOLERANCE {
                return Err(bad(
                    format!("transition_matrix[{i}]"),
                    format!("sums to {sum}, expected 1"),
                ));
            }
        }
        for (i, &v) in file.initial_probs.iter().enumerate() {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(
                    format!("initial_probs[{i}]"),
                    format!("{v}; expected a probability in [0, 1]"),
                ));
            }
        }
        let sum: f64 = file.initial_probs.iter().sum();
        if (sum - 1.0).abs() > hmm::STOCHASTIC_TOLERANCE {
            return Err(bad(
                "initial_probs".into(),
                format!("sums to {sum}, expected 1"),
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
            let noise = NoiseVar::new(st.noise_var.clone())
                .map_err(|e| bad(f("noise_var"), e.to_string()))?;
            states.push(LfmState { params, noise });
        }
        let emission = LfmEmission::new(chi.clone(), file.first_point, states)
            .map_err(|e| bad("states".into(), format!("covariance cannot be used: {e}")))?;
        let mut m = Self::from_parts(
            file.outputs,
            file.input_scale,
            file.initial_probs,
            &file.transition_matrix,
            emission,
        )
        .map_err(|e| bad("initial_probs/transition_matrix".into(), e.to_string()))?;
        m.fit = file.fit;
        Ok(m)
    }
}

fn termination_name(t: hmm::Termination) -> &'static str {
    match t {
        hmm::Termination::Converged => "converged",
        _ => "max_iter",
    }
}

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
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fit: Option<FitInfo>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateFile {
    spring: Vec<f64>,
    damper: Vec<f64>,
    sensitivity: Vec<Vec<f64>>,
    lengthscale: Vec<f64>,
    noise_var: Vec<f64>,
}
