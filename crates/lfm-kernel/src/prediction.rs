//! Predictions of every frame and output of a trajectory after conditioning on its Viterbi
//! path and its observed values, with missing values and outputs that may be missing
//! entirely (`docs/model.md`, *Prediction*).

use faer::Mat;

use crate::emission::{LfmEmission, LfmState, StartDist};
use crate::gp::Cholesky;
use crate::lfm_error::LfmError;
use crate::missing::SegmentObs;
use crate::model::HmmLfm;
use crate::options::{FitOption, OptionError};
use crate::params::{LfmParams, NoiseVar};
use crate::trajectory::Trajectory;

/// Per-frame predictions of a trajectory ([`HmmLfm::predict_outputs`]), user units.
///
/// Frames are those the model covers: `N (S − 1) + 1` for `N` whole segments of `S` frames
/// (trailing frames after the last whole segment are not modelled); with variable-length
/// segments, up to the last frame of the Viterbi segmentation. Matrices are frame-major:
/// entry `(frame, output)` is at `frame · D + output`.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputPrediction {
    /// Number of outputs `D`.
    pub n_outputs: usize,
    /// The Viterbi state of every frame; a frame shared by two segments has the later one's.
    pub states: Vec<usize>,
    /// The Viterbi path, one state per segment (on the observed outputs).
    pub segment_states: Vec<usize>,
    /// First frame of every segment of the path (the previous segment's last).
    pub segment_starts: Vec<usize>,
    /// `log p(Y_observed, z*)` of the path, user units.
    pub log_probability: f64,
    /// Predictive mean of every frame and output.
    pub mean: Vec<f64>,
    /// Predictive standard deviation of an observation (noise included).
    pub sd: Vec<f64>,
    /// Predictive standard deviation of the noise-free output.
    pub sd_noise_free: Vec<f64>,
}

impl OutputPrediction {
    /// Number of frames predicted.
    pub fn n_frames(&self) -> usize {
        self.states.len()
    }

    /// The predictive mean of `frame` and `output`.
    pub fn mean_at(&self, frame: usize, output: usize) -> f64 {
        self.mean[frame * self.n_outputs + output]
    }

    /// The predictive standard deviation (noise included) of `frame` and `output`.
    pub fn sd_at(&self, frame: usize, output: usize) -> f64 {
        self.sd[frame * self.n_outputs + output]
    }
}

/// One state's covariances of a segment: `K_ff` (noise-free) and `K_yy` (observed), model
/// units, `S·D`, time-major.
struct StateCov {
    kff: Mat<f64>,
    kyy: Mat<f64>,
}

impl StateCov {
    fn new(st: &LfmState, chi: &[f64]) -> Result<Self, LfmError> {
        Ok(Self {
            kff: crate::kernel::kff_grid(&st.params, chi)?,
            kyy: crate::kernel::kyy_grid(&st.params, &st.noise, chi)?,
        })
    }

    /// The conditional mean and variance, given what `obs` observes, of every entry's
    /// noise-free value measured from its output's level (`SegmentObs::level`): `f[j]` from an
    /// observed first value, `c_d + f[j]` from the last value before the segment (`c_d` the
    /// step to the missing first value), `f[j] − r[ref]` from the first observed value of an
    /// output measured by differences.
    fn predict(&self, obs: &SegmentObs) -> Result<(Vec<f64>, Vec<f64>), LfmError> {
        let n = self.kff.nrows();
        let d = obs.level_var.len();
        let chol = Cholesky::new(obs.project(self.kyy.as_ref()).as_ref())?;
        let m = obs.len();
        // Cov(target j, row a) and Var(target j)
        let row_cov = |j: usize, a: usize| -> f64 {
            let (i, r) = obs.rows[a];
            let o = j % d;
            let mut c = self.kff[(j, i)] - r.map_or(0.0, |r| self.kff[(j, r)]);
            if let Some(q) = obs.reference[o] {
                c -= self.kyy[(q, i)] - r.map_or(0.0, |r| self.kyy[(q, r)]);
            }
            if i >= d && i % d == o {
                c += obs.level_var[o];
            }
            c
        };
        let prior = |j: usize| -> f64 {
            let o = j % d;
            let mut v = self.kff[(j, j)] + obs.level_var[o];
            if let Some(q) = obs.reference[o] {
                v += self.kyy[(q, q)] - 2.0 * self.kff[(j, q)];
            }
            v
        };
        let mut ct = Mat::<f64>::from_fn(m, n, |a, j| row_cov(j, a));
        chol.solve_lower_in_place(ct.as_mut());
        let mut z = Mat::<f64>::from_fn(m, 1, |a, _| obs.values[a]);
        chol.solve_lower_in_place(z.as_mut());
        let mean = (0..n)
            .map(|j| (0..m).map(|a| ct[(a, j)] * z[(a, 0)]).sum())
            .collect();
        let var = (0..n)
            .map(|j| {
                let q: f64 = (0..m).map(|a| ct[(a, j)] * ct[(a, j)]).sum();
                (prior(j) - q).max(0.0)
            })
            .collect();
        Ok((mean, var))
    }
}

impl HmmLfm {
    /// The same model on a subset of its outputs, `keep` (indices into
    /// [`outputs`](HmmLfm::outputs), in the order given): every state's LFM restricted to
    /// those outputs, which is exactly the marginal of the kept outputs (their covariance is
    /// a block of `K_yy`), with the same `π`, `A`, sample locations, first-point mode and
    /// input scale.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] for an empty list, a repeated index or one out of range.
    pub fn restrict_outputs(&self, keep: &[usize]) -> Result<HmmLfm, LfmError> {
        let em = self.emission();
        let (d, q) = (em.n_outputs(), em.n_forces());
        check_outputs(keep, d, FitOption::Outputs, "keep", false)?;
        let states = em
            .states()
            .iter()
            .map(|st| {
                let p = &st.params;
                let params = LfmParams::from_flat(
                    keep.iter().map(|&o| p.spring()[o]).collect(),
                    keep.iter().map(|&o| p.damper()[o]).collect(),
                    keep.iter()
                        .flat_map(|&o| (0..q).map(move |f| p.sensitivity(o, f)))
                        .collect(),
                    p.lengthscale().to_vec(),
                )?;
                let noise = NoiseVar::new(keep.iter().map(|&o| st.noise.as_slice()[o]).collect())?;
                let mut s = LfmState::new(params, noise);
                s.start = st.start.as_ref().map(|sd| StartDist {
                    mean: keep.iter().map(|&o| sd.mean[o]).collect(),
                    var: keep.iter().map(|&o| sd.var[o]).collect(),
                });
                Ok(s)
            })
            .collect::<Result<Vec<_>, LfmError>>()?;
        let emission = LfmEmission::new(em.sample_locations().to_vec(), em.first_point(), states)?;
        HmmLfm::from_parts(
            keep.iter().map(|&o| self.outputs()[o].clone()).collect(),
            self.input_scale(),
            self.hmm().initial_probs().to_vec(),
            &self.hmm().transition_matrix().to_rows(),
            emission,
        )
    }

    /// Predicts every frame and output of `t` (user units), whose missing values (`NaN`) and
    /// whose outputs `missing` (indices, treated as missing in every frame) are unobserved
    /// (`docs/model.md`, *Prediction* and *Missing values*):
    ///
    /// 1. The Viterbi path on what is observed ([`HmmLfm::segment`] handles missing values).
    /// 2. Each segment's noise-free residual conditioned, under its state's GP, on the
    ///    segment's observed values (the residual is 0 at the first sample for every output).
    /// 3. An output with a level in the segment (its first value, or where that is missing
    ///    the value interpolated from its neighbours, with that error): the level plus the
    ///    conditional residual; an output with no value in the segment and its first value
    ///    missing: the previous segment's prediction of the shared frame (mean and variance
    ///    carried forward), and for the first segment the learned start of its state (or 0,
    ///    where the model has none, as in sampling).
    ///
    /// Standard deviations: `sd_noise_free` of the conditional noise-free output (for a missing
    /// output including the variance of its start) and `sd` of an observation (plus the state's
    /// noise variance). The variance of a missing output grows along the trajectory: nothing
    /// observed pins its level.
    ///
    /// With variable-length segments every segment of the Viterbi segmentation is predicted
    /// from its state's LFM on its first sample locations, as it is scored.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] for a repeated or out-of-range index or every output
    /// missing; a trajectory of the wrong width or shorter than one segment.
    pub fn predict_outputs(
        &self,
        t: &Trajectory,
        missing: &[usize],
    ) -> Result<OutputPrediction, LfmError> {
        let em = self.emission();
        let d = em.n_outputs();
        check_outputs(missing, d, FitOption::Missing, "missing", true)?;
        if missing.len() >= d {
            return Err(OptionError::new(
                FitOption::Missing,
                format!("{} of {d} outputs", missing.len()),
                "at least one observed output",
            )
            .into());
        }
        crate::model::check_trajectories(std::slice::from_ref(t), d, self.segment_lengths().0)?;
        // the outputs named missing are missing in every frame
        let t = if missing.is_empty() {
            t.clone()
        } else {
            let mut data = t.as_slice().to_vec();
            for (j, v) in data.iter_mut().enumerate() {
                if missing.contains(&(j % d)) {
                    *v = f64::NAN;
                }
            }
            Trajectory::new(d, data)?
        };
        let path = self.segment(&t)?;
        let chi = em.sample_locations();
        let mut cov: Vec<Option<StateCov>> = (0..self.n_states()).map(|_| None).collect();
        for &k in &path.states {
            if cov[k].is_none() {
                cov[k] = Some(StateCov::new(&em.states()[k], chi)?);
            }
        }
        let c = self.input_scale();
        let c2 = c * c;
        let model = t.scaled(1.0 / c);
        let steps = crate::missing::step_variances(&model);
        let n_frames = path.end_frames.last().map_or(1, |e| e + 1);
        let mut mean = vec![0.0; n_frames * d];
        let mut var_obs = vec![0.0; n_frames * d];
        let mut var_nf = vec![0.0; n_frames * d];
        let mut states = vec![0usize; n_frames];
        // the level of an output with no value in a segment and its first value missing: the
        // previous segment's prediction of the shared frame (mean, observation variance,
        // noise-free variance), and for the first segment the learned start of its state
        let first = &em.states()[path.states[0]];
        let mut start: Vec<(f64, f64, f64)> = (0..d)
            .map(|o| match &first.start {
                Some(sd) => {
                    let v = c2 * sd.var[o];
                    (
                        c * sd.mean[o],
                        v,
                        (v - c2 * first.noise.as_slice()[o]).max(0.0),
                    )
                }
                None => (0.0, 0.0, 0.0),
            })
            .collect();
        for (n, &k) in path.states.iter().enumerate() {
            // the segment's frames: all `S` of a fixed-length one, the first `s` of the
            // state's longest one with variable lengths (leading blocks of its covariances)
            let (f0, s) = (
                path.start_frames[n],
                path.end_frames[n] - path.start_frames[n] + 1,
            );
            let obs = SegmentObs::of_window(&model, f0, s, &steps);
            let (mf, vf) = cov[k]
                .as_ref()
                .expect("covariances of every state on the path")
                .predict(&obs)?;
            let noise = em.states()[k].noise.as_slice();
            for i in 0..s {
                let f = f0 + i;
                states[f] = k;
                for o in 0..d {
                    let j = i * d + o;
                    let (m, vo, vn) = if obs.level[o].is_nan() {
                        // measured from the previous prediction of the shared frame
                        let (ms, vs, vsn) = start[o];
                        if i == 0 {
                            (ms, vs, vsn)
                        } else {
                            let vn = vs + c2 * vf[j];
                            (ms + c * mf[j], vn + c2 * noise[o], vn)
                        }
                    } else {
                        let vn = c2 * vf[j];
                        (c * (obs.level[o] + mf[j]), vn + c2 * noise[o], vn)
                    };
                    mean[f * d + o] = m;
                    var_obs[f * d + o] = vo;
                    var_nf[f * d + o] = vn;
                }
            }
            let last = (f0 + s - 1) * d;
            for o in 0..d {
                start[o] = (mean[last + o], var_obs[last + o], var_nf[last + o]);
            }
        }
        Ok(OutputPrediction {
            n_outputs: d,
            states,
            segment_starts: path.start_frames,
            segment_states: path.states,
            log_probability: path.log_probability,
            mean,
            sd: var_obs.into_iter().map(f64::sqrt).collect(),
            sd_noise_free: var_nf.into_iter().map(f64::sqrt).collect(),
        })
    }
}

/// Output indices: below `d`, none repeated, and (unless `may_be_empty`) at least one.
fn check_outputs(
    list: &[usize],
    d: usize,
    option: FitOption,
    what: &str,
    may_be_empty: bool,
) -> Result<(), LfmError> {
    if list.is_empty() && !may_be_empty {
        return Err(OptionError::new(option, format!("{what} = []"), "at least one output").into());
    }
    for (i, &o) in list.iter().enumerate() {
        if o >= d {
            return Err(OptionError::new(
                option,
                format!("{what}[{i}] = {o}"),
                format!("an output index below {d}"),
            )
            .into());
        }
        if list[..i].contains(&o) {
            return Err(
                OptionError::new(option, format!("{what}[{i}] = {o}"), "each output once").into(),
            );
        }
    }
    Ok(())
}

/// A state's covariance of one segment ([`HmmLfm::segment_covariance`]), user units.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentCovariance {
    /// The sample location of every entry (time-major: entry `i·D + d` is output `d` at
    /// `χ_i`; without the first sample when conditional).
    pub times: Vec<f64>,
    /// The output of every entry.
    pub outputs: Vec<usize>,
    /// The `n × n` matrix, row-major.
    pub matrix: Vec<f64>,
}

impl SegmentCovariance {
    /// Number of entries `n`.
    pub fn dim(&self) -> usize {
        self.times.len()
    }

    /// Entry `(i, j)`.
    pub fn at(&self, i: usize, j: usize) -> f64 {
        self.matrix[i * self.dim() + j]
    }

    /// The correlation matrix `C_ij / √(C_ii C_jj)` (0 where a variance is 0).
    #[must_use]
    pub fn to_correlation(&self) -> Self {
        let n = self.dim();
        let sd: Vec<f64> = (0..n).map(|i| self.at(i, i).max(0.0).sqrt()).collect();
        let matrix = (0..n * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                if sd[i] > 0.0 && sd[j] > 0.0 {
                    (self.matrix[ij] / (sd[i] * sd[j])).clamp(-1.0, 1.0)
                } else {
                    0.0
                }
            })
            .collect();
        Self {
            times: self.times.clone(),
            outputs: self.outputs.clone(),
            matrix,
        }
    }
}

impl HmmLfm {
    /// State `state`'s covariance of one segment's residual, `c² K_yy(θ_k)` over every output and
    /// sample location (`S·D`, time-major), in the data's squared units. With `conditional`,
    /// the covariance of the samples after the first given the first, `(S−1)·D` entries: what
    /// the state's density uses in condition mode (`docs/model.md`, *The autoregressive
    /// emission*); the unconditioned one also carries the spread of where segments start.
    ///
    /// # Errors
    /// [`LfmError::InvalidOption`] for a state out of range.
    pub fn segment_covariance(
        &self,
        state: usize,
        conditional: bool,
    ) -> Result<SegmentCovariance, LfmError> {
        self.check_state(state)?;
        let em = self.emission();
        let (d, chi) = (em.n_outputs(), em.sample_locations());
        let st = &em.states()[state];
        let k = crate::kernel::kyy_grid(&st.params, &st.noise, chi)?;
        let c2 = self.input_scale() * self.input_scale();
        let n = k.nrows();
        let (first, cov) = if conditional {
            let lead: Vec<usize> = (0..d).collect();
            let (free, _, cov) = crate::gp::condition(k.as_ref(), &lead, &vec![0.0; d])?;
            debug_assert_eq!(free.len(), n - d);
            (d, cov)
        } else {
            (0, k)
        };
        let m = n - first;
        Ok(SegmentCovariance {
            times: (first..n).map(|j| chi[j / d]).collect(),
            outputs: (first..n).map(|j| j % d).collect(),
            matrix: (0..m * m).map(|ij| c2 * cov[(ij / m, ij % m)]).collect(),
        })
    }
}
