//! A full-covariance Gaussian emission.
//!
//! A sequence is `[Vec<f64>]`: one `Vec` of `D` values per step (`T × D`, row = step).
//! State `k` emits `y_n ~ N(μ_k, Σ_k)` independently of earlier steps.
//!
//! # Formula
//! `log N(y; μ, Σ) = −½ D log 2π − Σ_i log L_ii − ½ ‖L⁻¹ (y − μ)‖²` with `Σ = L Lᵀ` (Cholesky
//! by faer). The M-step of state `k` is the weighted mean and covariance
//!
//! ```text
//! N_k = Σ_n γ_n(k),   μ_k = Σ_n γ_n(k) y_n / N_k,
//! Σ_k = Σ_n γ_n(k) (y_n − μ_k)(y_n − μ_k)ᵀ / N_k + f·I
//! ```
//!
//! with the covariance floor `f` (see [`GaussianEmission::covariance_floor`]). Because of the
//! floor the update is not the exact maximiser of the expected log-likelihood, so it is
//! accepted only if it does not decrease it (generalised EM); it virtually always does.
//! Statistics are accumulated relative to the current means (less cancellation).

use rand::Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;

use crate::{Emission, GaussianParameter, HmmError, LearnEmission, MStep, RowMatrix, Setting};

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Rows per parallel task when evaluating log-likelihoods.
const CHUNK_ROWS: usize = 2048;

/// A full-covariance Gaussian emission with `K` states of dimension `D`.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianEmission {
    dim: usize,
    states: Vec<GaussianState>,
    floor: f64,
}

/// The parameters of one state, with their Cholesky factor (validated).
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianState {
    mean: Vec<f64>,
    /// `D × D`, row-major, symmetric.
    covariance: Vec<f64>,
    /// Lower Cholesky factor `L`, row-major (upper part zero).
    chol: Vec<f64>,
    /// `L⁻¹`, row-major, lower triangular.
    inv_chol: Vec<f64>,
    /// `−½ D log 2π − Σ log L_ii`.
    log_norm: f64,
}

impl GaussianState {
    /// Validates and factors; `None` if `covariance` is not positive definite.
    fn factor(mean: Vec<f64>, covariance: Vec<f64>) -> Option<Self> {
        let d = mean.len();
        let m = faer::Mat::<f64>::from_fn(d, d, |i, j| covariance[i * d + j]);
        let llt = m.llt(faer::Side::Lower).ok()?;
        let l = llt.L();
        let mut chol = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..=i {
                chol[i * d + j] = l[(i, j)];
            }
        }
        if (0..d).any(|i| chol[i * d + i] <= 0.0 || !chol[i * d + i].is_finite()) {
            return None;
        }
        // L⁻¹ by forward substitution on the columns of the identity.
        let mut inv = vec![0.0; d * d];
        for c in 0..d {
            for i in c..d {
                let mut s = if i == c { 1.0 } else { 0.0 };
                for j in c..i {
                    s -= chol[i * d + j] * inv[j * d + c];
                }
                inv[i * d + c] = s / chol[i * d + i];
            }
        }
        let log_det_half: f64 = (0..d).map(|i| chol[i * d + i].ln()).sum();
        let log_norm = -0.5 * d as f64 * LN_2PI - log_det_half;
        if !log_norm.is_finite() || inv.iter().any(|v| !v.is_finite()) {
            return None;
        }
        Some(GaussianState {
            mean,
            covariance,
            chol,
            inv_chol: inv,
            log_norm,
        })
    }

    /// The mean (`D` values).
    #[must_use]
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The covariance (`D × D`, row-major).
    #[must_use]
    pub fn covariance(&self) -> &[f64] {
        &self.covariance
    }

    #[inline]
    fn log_density(&self, y: &[f64], diff: &mut [f64]) -> f64 {
        let d = self.mean.len();
        for ((t, &a), &b) in diff.iter_mut().zip(y).zip(&self.mean) {
            *t = a - b;
        }
        let mut q = 0.0;
        for (i, row) in self.inv_chol.chunks_exact(d).enumerate() {
            let z: f64 = row[..=i].iter().zip(&diff[..=i]).map(|(a, b)| a * b).sum();
            q += z * z;
        }
        self.log_norm - 0.5 * q
    }

    /// `tr(Σ⁻¹ W) = Σ_i (L⁻¹ W L⁻ᵀ)_ii` for a symmetric `W`.
    fn trace_inv_times(&self, w: &[f64]) -> f64 {
        let d = self.mean.len();
        let mut tr = 0.0;
        let mut v = vec![0.0; d];
        for i in 0..d {
            let li = &self.inv_chol[i * d..(i + 1) * d];
            // v = W l_iᵀ
            for (r, vr) in v.iter_mut().enumerate() {
                *vr = (0..=i).map(|j| w[r * d + j] * li[j]).sum();
            }
            tr += (0..=i).map(|j| li[j] * v[j]).sum::<f64>();
        }
        tr
    }

    /// `Σ_n γ_n log N(y_n; μ, Σ)` from the total weight `n` and the weighted scatter `w`
    /// about `μ`.
    fn expected_log_likelihood(&self, n: f64, w: &[f64]) -> f64 {
        n * self.log_norm - 0.5 * self.trace_inv_times(w)
    }
}

/// Validates a covariance: shape `D × D`, finite, symmetric (to 1e-10 of its largest
/// diagonal entry); returns it symmetrised, row-major.
fn checked_covariance(state: usize, dim: usize, c: &RowMatrix) -> Result<Vec<f64>, HmmError> {
    let parameter = GaussianParameter::Covariance;
    if c.rows() != dim || c.cols() != dim {
        return Err(HmmError::ParameterDimension {
            parameter,
            state,
            expected: dim,
            found: if c.rows() != dim { c.rows() } else { c.cols() },
        });
    }
    if c.as_slice().iter().any(|v| !v.is_finite()) {
        return Err(HmmError::NonFiniteParameter { parameter, state });
    }
    let scale = (0..dim).map(|i| c[(i, i)].abs()).fold(0.0, f64::max);
    let mut out = c.as_slice().to_vec();
    for i in 0..dim {
        for j in 0..i {
            if (c[(i, j)] - c[(j, i)]).abs() > 1e-10 * scale {
                return Err(HmmError::CovarianceNotSymmetric {
                    state,
                    row: i,
                    column: j,
                });
            }
            let s = 0.5 * (c[(i, j)] + c[(j, i)]);
            out[i * dim + j] = s;
            out[j * dim + i] = s;
        }
    }
    Ok(out)
}

fn check_floor(floor: f64) -> Result<f64, HmmError> {
    if floor.is_finite() && floor >= 0.0 {
        Ok(floor)
    } else {
        Err(HmmError::InvalidSetting {
            setting: Setting::CovarianceFloor,
            value: floor,
        })
    }
}

impl GaussianEmission {
    /// Default relative covariance floor (see [`GaussianEmission::covariance_floor`]).
    pub const DEFAULT_RELATIVE_FLOOR: f64 = 1e-6;

    /// An emission from the means (`K × D`, row `k` = mean of state `k`) and covariances
    /// (`K` matrices of `D × D`). The covariance floor is set to
    /// [`DEFAULT_RELATIVE_FLOOR`](Self::DEFAULT_RELATIVE_FLOOR) times the mean diagonal entry
    /// of the given covariances; change it with
    /// [`with_covariance_floor`](Self::with_covariance_floor).
    ///
    /// # Errors
    /// [`HmmError::NoStates`], [`HmmError::StateCountMismatch`] (number of covariances),
    /// [`HmmError::ParameterDimension`] (`D = 0` or a covariance of the wrong size),
    /// [`HmmError::NonFiniteParameter`], [`HmmError::CovarianceNotSymmetric`],
    /// [`HmmError::CovarianceNotPositiveDefinite`].
    pub fn new(means: &RowMatrix, covariances: &[RowMatrix]) -> Result<Self, HmmError> {
        let k = means.rows();
        let dim = means.cols();
        if k == 0 {
            return Err(HmmError::NoStates);
        }
        if covariances.len() != k {
            return Err(HmmError::StateCountMismatch {
                operand: crate::Operand::Emission,
                expected: k,
                found: covariances.len(),
            });
        }
        if dim == 0 {
            return Err(HmmError::ParameterDimension {
                parameter: GaussianParameter::Mean,
                state: 0,
                expected: 1,
                found: 0,
            });
        }
        let mut states = Vec::with_capacity(k);
        let mut diag_sum = 0.0;
        for (state, c) in covariances.iter().enumerate() {
            let mean = means.row(state).to_vec();
            if mean.iter().any(|v| !v.is_finite()) {
                return Err(HmmError::NonFiniteParameter {
                    parameter: GaussianParameter::Mean,
                    state,
                });
            }
            let cov = checked_covariance(state, dim, c)?;
            diag_sum += (0..dim).map(|i| cov[i * dim + i]).sum::<f64>();
            states.push(
                GaussianState::factor(mean, cov)
                    .ok_or(HmmError::CovarianceNotPositiveDefinite { state })?,
            );
        }
        let floor = Self::DEFAULT_RELATIVE_FLOOR * diag_sum / (k * dim) as f64;
        Ok(GaussianEmission { dim, states, floor })
    }

    /// Sets the covariance floor (absolute).
    ///
    /// # Errors
    /// [`HmmError::InvalidSetting`] unless `floor` is finite and `≥ 0`.
    pub fn with_covariance_floor(mut self, floor: f64) -> Result<Self, HmmError> {
        self.floor = check_floor(floor)?;
        Ok(self)
    }

    /// The covariance floor `f`, added to the diagonal of every covariance the M-step
    /// estimates, so that a state with few or collinear observations keeps a positive definite
    /// covariance. Absolute (in squared data units); by default `1e-6` times the mean diagonal
    /// entry of the initial covariances, or of the data covariance after
    /// [`LearnEmission::initialize`].
    #[must_use]
    pub fn covariance_floor(&self) -> f64 {
        self.floor
    }

    /// Dimension `D` of the observations.
    #[must_use]
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The parameters of state `k`.
    ///
    /// # Panics
    /// If `k >= n_states`.
    #[must_use]
    pub fn state(&self, k: usize) -> &GaussianState {
        &self.states[k]
    }

    /// The mean of state `k` (`D` values).
    ///
    /// # Panics
    /// If `k >= n_states`.
    #[must_use]
    pub fn mean(&self, k: usize) -> &[f64] {
        &self.states[k].mean
    }

    /// The covariance of state `k` (`D × D`, row-major).
    ///
    /// # Panics
    /// If `k >= n_states`.
    #[must_use]
    pub fn covariance(&self, k: usize) -> &[f64] {
        &self.states[k].covariance
    }

    fn check_sequence(&self, sequence: &[Vec<f64>]) -> Result<(), HmmError> {
        for (step, y) in sequence.iter().enumerate() {
            if y.len() != self.dim {
                return Err(HmmError::ObservationDimension {
                    step,
                    expected: self.dim,
                    found: y.len(),
                });
            }
            if let Some(component) = y.iter().position(|v| !v.is_finite()) {
                return Err(HmmError::NonFiniteObservation { step, component });
            }
        }
        Ok(())
    }

    /// Fills `out` (`rows.len() × K`, row-major) for rows already checked.
    fn fill_rows(&self, rows: &[Vec<f64>], out: &mut [f64]) {
        match self.dim {
            1 => self.fill_rows_fixed::<1>(rows, out),
            2 => self.fill_rows_fixed::<2>(rows, out),
            3 => self.fill_rows_fixed::<3>(rows, out),
            4 => self.fill_rows_fixed::<4>(rows, out),
            5 => self.fill_rows_fixed::<5>(rows, out),
            6 => self.fill_rows_fixed::<6>(rows, out),
            8 => self.fill_rows_fixed::<8>(rows, out),
            _ => {
                let k = self.states.len();
                let mut diff = vec![0.0; self.dim];
                for (s, st) in self.states.iter().enumerate() {
                    for (y, o) in rows.iter().zip(out.chunks_exact_mut(k)) {
                        o[s] = st.log_density(y, &mut diff);
                    }
                }
            }
        }
    }

    /// [`fill_rows`](Self::fill_rows) for a dimension known at compile time (same arithmetic,
    /// same order, unrolled): state-outer, so one state's parameters stay in registers.
    #[allow(clippy::needless_range_loop)]
    fn fill_rows_fixed<const D: usize>(&self, rows: &[Vec<f64>], out: &mut [f64]) {
        let k = self.states.len();
        for (s, st) in self.states.iter().enumerate() {
            let mut mu = [0.0; D];
            mu.copy_from_slice(&st.mean);
            let mut l = [[0.0; D]; D];
            for (i, li) in l.iter_mut().enumerate() {
                li.copy_from_slice(&st.inv_chol[i * D..(i + 1) * D]);
            }
            for (y, o) in rows.iter().zip(out.chunks_exact_mut(k)) {
                let mut diff = [0.0; D];
                for i in 0..D {
                    diff[i] = y[i] - mu[i];
                }
                let mut q = 0.0;
                for i in 0..D {
                    let mut z = 0.0;
                    for j in 0..=i {
                        z += l[i][j] * diff[j];
                    }
                    q += z * z;
                }
                o[s] = st.log_norm - 0.5 * q;
            }
        }
    }
}

/// Statistics of [`GaussianEmission`], relative to the current means `μ_k`:
/// `N_k = Σ γ`, `Σ γ (y − μ_k)` and `Σ γ (y − μ_k)(y − μ_k)ᵀ`.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianStats {
    dim: usize,
    n: Vec<f64>,
    /// `K × D`.
    first: Vec<f64>,
    /// `K × D × D` (full, symmetric).
    second: Vec<f64>,
}

impl GaussianStats {
    /// Total responsibility `N_k` of each state.
    #[must_use]
    pub fn responsibilities(&self) -> &[f64] {
        &self.n
    }
}

/// Options of [`GaussianEmission`]'s initialisation from data.
///
/// Means: k-means++ seeding on all observations (pooled over sequences) followed by
/// `kmeans_iterations` Lloyd iterations (default 10); covariances: the pooled data covariance
/// plus the floor, for every state; floor: `relative_floor` (default 1e-6) times the mean
/// diagonal entry of the data covariance (or `relative_floor` itself if that is 0).
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianInit {
    kmeans_iterations: usize,
    relative_floor: f64,
}

impl Default for GaussianInit {
    fn default() -> Self {
        GaussianInit {
            kmeans_iterations: 10,
            relative_floor: GaussianEmission::DEFAULT_RELATIVE_FLOOR,
        }
    }
}

impl GaussianInit {
    /// The defaults.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of Lloyd iterations after the k-means++ seeding.
    #[must_use]
    pub fn kmeans_iterations(mut self, n: usize) -> Self {
        self.kmeans_iterations = n;
        self
    }

    /// Covariance floor relative to the mean data variance (checked by
    /// [`LearnEmission::initialize`]: finite, `≥ 0`).
    #[must_use]
    pub fn relative_floor(mut self, f: f64) -> Self {
        self.relative_floor = f;
        self
    }
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means++ seeding then Lloyd iterations; returns `k` centres.
/// Seeded k-means++ centres of `points` (all of one dimension) refined by `iters` Lloyd
/// iterations: the first centre is a uniformly drawn point, each further one a point drawn
/// with probability proportional to its squared distance to the nearest centre so far.
/// Returns `k` centres; an empty cluster keeps its centre.
///
/// # Panics
/// If `points` is empty or `k == 0`.
pub fn kmeans<R: Rng + ?Sized>(
    points: &[&[f64]],
    k: usize,
    iters: usize,
    rng: &mut R,
) -> Vec<Vec<f64>> {
    let n = points.len();
    let mut centres: Vec<Vec<f64>> = Vec::with_capacity(k);
    centres.push(points[rng.random_range(0..n)].to_vec());
    let mut d2: Vec<f64> = points.iter().map(|p| sq_dist(p, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let idx = if total > 0.0 {
            let u = rng.random::<f64>() * total;
            let mut cum = 0.0;
            let mut pick = n - 1;
            for (i, &d) in d2.iter().enumerate() {
                cum += d;
                if u < cum {
                    pick = i;
                    break;
                }
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        let c = points[idx].to_vec();
        for (d, p) in d2.iter_mut().zip(points) {
            *d = d.min(sq_dist(p, &c));
        }
        centres.push(c);
    }
    let dim = centres[0].len();
    for _ in 0..iters {
        let mut sums = vec![vec![0.0; dim]; k];
        let mut counts = vec![0usize; k];
        for p in points {
            let mut best = 0;
            let mut bd = f64::INFINITY;
            for (j, c) in centres.iter().enumerate() {
                let d = sq_dist(p, c);
                if d < bd {
                    bd = d;
                    best = j;
                }
            }
            counts[best] += 1;
            for (s, &x) in sums[best].iter_mut().zip(p.iter()) {
                *s += x;
            }
        }
        for ((c, s), &m) in centres.iter_mut().zip(&sums).zip(&counts) {
            if m > 0 {
                for (ci, &si) in c.iter_mut().zip(s) {
                    *ci = si / m as f64;
                }
            }
        }
    }
    centres
}

impl Emission for GaussianEmission {
    type Sequence = [Vec<f64>];
    type SequenceBuf = Vec<Vec<f64>>;
    type Observation = Vec<f64>;
    type Error = HmmError;

    fn n_states(&self) -> usize {
        self.states.len()
    }

    fn n_steps(&self, sequence: &[Vec<f64>]) -> usize {
        sequence.len()
    }

    /// Evaluated in parallel over blocks of steps for long sequences (each entry is computed
    /// the same way whatever the number of threads).
    fn log_likelihoods(&self, sequence: &[Vec<f64>], out: &mut RowMatrix) -> Result<(), HmmError> {
        self.check_sequence(sequence)?;
        let k = self.states.len();
        let out = out.as_mut_slice();
        if sequence.len() > CHUNK_ROWS {
            out.par_chunks_mut(CHUNK_ROWS * k)
                .zip(sequence.par_chunks(CHUNK_ROWS))
                .for_each(|(o, rows)| self.fill_rows(rows, o));
        } else {
            self.fill_rows(sequence, out);
        }
        Ok(())
    }

    fn sample<R: Rng + ?Sized>(
        &self,
        state: usize,
        _previous: Option<&Vec<f64>>,
        rng: &mut R,
    ) -> Result<Vec<f64>, HmmError> {
        let st = &self.states[state];
        let d = self.dim;
        let z: Vec<f64> = (0..d).map(|_| rng.sample(StandardNormal)).collect();
        Ok((0..d)
            .map(|i| st.mean[i] + (0..=i).map(|j| st.chol[i * d + j] * z[j]).sum::<f64>())
            .collect())
    }

    fn assemble_sequence(&self, observations: Vec<Vec<f64>>) -> Result<Vec<Vec<f64>>, HmmError> {
        Ok(observations)
    }

    /// `K (D + D(D + 1)/2)`.
    fn n_free_params(&self) -> usize {
        let d = self.dim;
        self.states.len() * (d + d * (d + 1) / 2)
    }
}

impl LearnEmission for GaussianEmission {
    type InitOptions = GaussianInit;
    type Stats = GaussianStats;
    type StateParams = GaussianState;

    /// # Errors
    /// [`HmmError::NoObservations`], [`HmmError::ObservationDimension`] (observations of
    /// differing lengths, or of length 0), [`HmmError::NonFiniteObservation`],
    /// [`HmmError::InvalidSetting`] for a bad relative floor, [`HmmError::NoStates`],
    /// [`HmmError::CovarianceNotPositiveDefinite`] if the floor is 0 and the data are
    /// degenerate.
    fn initialize<R: Rng + ?Sized>(
        options: &GaussianInit,
        sequences: &[&[Vec<f64>]],
        n_states: usize,
        rng: &mut R,
    ) -> Result<Self, HmmError> {
        let rel = check_floor(options.relative_floor)?;
        if n_states == 0 {
            return Err(HmmError::NoStates);
        }
        let points: Vec<&[f64]> = sequences
            .iter()
            .flat_map(|s| s.iter().map(Vec::as_slice))
            .collect();
        let Some(first) = points.first() else {
            return Err(HmmError::NoObservations);
        };
        let dim = first.len();
        for (step, p) in points.iter().enumerate() {
            if p.len() != dim || dim == 0 {
                return Err(HmmError::ObservationDimension {
                    step,
                    expected: dim.max(1),
                    found: p.len(),
                });
            }
            if let Some(component) = p.iter().position(|v| !v.is_finite()) {
                return Err(HmmError::NonFiniteObservation { step, component });
            }
        }
        let n = points.len() as f64;
        let mut mean = vec![0.0; dim];
        for p in &points {
            for (m, &x) in mean.iter_mut().zip(p.iter()) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut cov = vec![0.0; dim * dim];
        for p in &points {
            for i in 0..dim {
                let di = p[i] - mean[i];
                for j in 0..=i {
                    cov[i * dim + j] += di * (p[j] - mean[j]);
                }
            }
        }
        for i in 0..dim {
            for j in 0..=i {
                let v = cov[i * dim + j] / n;
                cov[i * dim + j] = v;
                cov[j * dim + i] = v;
            }
        }
        let mean_var = (0..dim).map(|i| cov[i * dim + i]).sum::<f64>() / dim as f64;
        let floor = if mean_var > 0.0 { rel * mean_var } else { rel };
        for i in 0..dim {
            cov[i * dim + i] += floor;
        }
        let centres = kmeans(&points, n_states, options.kmeans_iterations, rng);
        let states = centres
            .into_iter()
            .enumerate()
            .map(|(state, c)| {
                GaussianState::factor(c, cov.clone())
                    .ok_or(HmmError::CovarianceNotPositiveDefinite { state })
            })
            .collect::<Result<_, _>>()?;
        Ok(GaussianEmission { dim, states, floor })
    }

    fn new_stats(&self) -> GaussianStats {
        let (k, d) = (self.states.len(), self.dim);
        GaussianStats {
            dim: d,
            n: vec![0.0; k],
            first: vec![0.0; k * d],
            second: vec![0.0; k * d * d],
        }
    }

    fn accumulate(
        &self,
        stats: &mut GaussianStats,
        sequence: &[Vec<f64>],
        gamma: &RowMatrix,
        _log_likelihoods: &RowMatrix,
    ) -> Result<(), HmmError> {
        self.check_sequence(sequence)?;
        let d = self.dim;
        let mut diff = vec![0.0; d];
        for (y, g) in sequence.iter().zip(gamma.iter_rows()) {
            for (k, (&gk, st)) in g.iter().zip(&self.states).enumerate() {
                if gk == 0.0 {
                    continue;
                }
                for ((t, &a), &b) in diff.iter_mut().zip(y).zip(&st.mean) {
                    *t = a - b;
                }
                stats.n[k] += gk;
                let first = &mut stats.first[k * d..(k + 1) * d];
                let second = &mut stats.second[k * d * d..(k + 1) * d * d];
                for i in 0..d {
                    let gi = gk * diff[i];
                    first[i] += gi;
                    for j in 0..=i {
                        second[i * d + j] += gi * diff[j];
                    }
                }
            }
        }
        Ok(())
    }

    fn merge_stats(&self, total: &mut GaussianStats, part: GaussianStats) {
        let add = |a: &mut [f64], b: &[f64]| a.iter_mut().zip(b).for_each(|(x, y)| *x += y);
        add(&mut total.n, &part.n);
        add(&mut total.first, &part.first);
        add(&mut total.second, &part.second);
    }

    fn m_step_state(
        &self,
        state: usize,
        stats: &GaussianStats,
    ) -> Result<MStep<GaussianState>, HmmError> {
        let d = stats.dim;
        let n = stats.n[state];
        if n.is_nan() || n <= 0.0 {
            return Ok(MStep::Keep);
        }
        let old = &self.states[state];
        let first = &stats.first[state * d..(state + 1) * d];
        let lower = &stats.second[state * d * d..(state + 1) * d * d];
        // Full symmetric scatter about the old mean.
        let mut w_old = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..=i {
                w_old[i * d + j] = lower[i * d + j];
                w_old[j * d + i] = lower[i * d + j];
            }
        }
        let delta: Vec<f64> = first.iter().map(|f| f / n).collect();
        let mean: Vec<f64> = old.mean.iter().zip(&delta).map(|(m, e)| m + e).collect();
        // Scatter about the new mean: W_old − N δ δᵀ.
        let mut w_new = w_old.clone();
        for i in 0..d {
            for j in 0..d {
                w_new[i * d + j] -= n * delta[i] * delta[j];
            }
        }
        let mut cov: Vec<f64> = w_new.iter().map(|w| w / n).collect();
        for i in 0..d {
            cov[i * d + i] += self.floor;
        }
        let Some(new) = GaussianState::factor(mean, cov) else {
            return Ok(MStep::Keep);
        };
        let q_new = new.expected_log_likelihood(n, &w_new);
        let q_old = old.expected_log_likelihood(n, &w_old);
        Ok(if q_new >= q_old {
            MStep::Update(new)
        } else {
            MStep::Keep
        })
    }

    fn set_state(&mut self, state: usize, params: GaussianState) -> Result<(), HmmError> {
        self.states[state] = params;
        Ok(())
    }

    fn state_params(&self, state: usize) -> Option<GaussianState> {
        self.states.get(state).cloned()
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn emission() -> GaussianEmission {
        let means = RowMatrix::from_rows(&[vec![0.0, 0.0], vec![3.0, -1.0]]).unwrap();
        let covs = vec![
            RowMatrix::from_rows(&[vec![1.0, 0.3], vec![0.3, 2.0]]).unwrap(),
            RowMatrix::from_rows(&[vec![0.5, -0.1], vec![-0.1, 0.4]]).unwrap(),
        ];
        GaussianEmission::new(&means, &covs).unwrap()
    }

    #[test]
    fn density_matches_closed_form() {
        let e = emission();
        let y = vec![vec![0.7, -0.2]];
        let mut out = RowMatrix::zeros(1, 2);
        e.log_likelihoods(&y, &mut out).unwrap();
        // State 0 by hand: Σ = [[1, .3], [.3, 2]], det = 1.91.
        let (a, b, c) = (1.0, 0.3, 2.0);
        let det: f64 = a * c - b * b;
        let (x0, x1) = (0.7, -0.2);
        let q = (c * x0 * x0 - 2.0 * b * x0 * x1 + a * x1 * x1) / det;
        let want = -LN_2PI - 0.5 * det.ln() - 0.5 * q;
        assert!(
            (out[(0, 0)] - want).abs() < 1e-14,
            "{} vs {want}",
            out[(0, 0)]
        );
    }

    #[test]
    fn validation() {
        let means = RowMatrix::from_rows(&[vec![0.0, 0.0]]).unwrap();
        let bad = RowMatrix::from_rows(&[vec![1.0, 2.0], vec![2.0, 1.0]]).unwrap();
        assert!(matches!(
            GaussianEmission::new(&means, &[bad]),
            Err(HmmError::CovarianceNotPositiveDefinite { state: 0 })
        ));
        let asym = RowMatrix::from_rows(&[vec![1.0, 0.2], vec![0.1, 1.0]]).unwrap();
        assert!(matches!(
            GaussianEmission::new(&means, &[asym]),
            Err(HmmError::CovarianceNotSymmetric {
                state: 0,
                row: 1,
                column: 0
            })
        ));
        let e = emission();
        let mut out = RowMatrix::zeros(2, 2);
        assert!(matches!(
            e.log_likelihoods(&[vec![0.0, 0.0], vec![1.0]], &mut out),
            Err(HmmError::ObservationDimension {
                step: 1,
                expected: 2,
                found: 1
            })
        ));
        assert!(matches!(
            e.log_likelihoods(&[vec![0.0, 0.0], vec![1.0, f64::NAN]], &mut out),
            Err(HmmError::NonFiniteObservation {
                step: 1,
                component: 1
            })
        ));
    }

    #[test]
    fn m_step_is_weighted_mean_and_covariance() {
        let e = emission();
        let seq = vec![vec![1.0, 2.0], vec![-1.0, 0.5], vec![0.5, 0.0]];
        let gamma =
            RowMatrix::from_rows(&[vec![0.2, 0.8], vec![0.5, 0.5], vec![1.0, 0.0]]).unwrap();
        let mut stats = e.new_stats();
        let lb = RowMatrix::zeros(3, 2);
        e.accumulate(&mut stats, &seq, &gamma, &lb).unwrap();
        let MStep::Update(st) = e.m_step_state(0, &stats).unwrap() else {
            panic!("expected an update")
        };
        let w = [0.2, 0.5, 1.0];
        let n: f64 = w.iter().sum();
        let mu: Vec<f64> = (0..2)
            .map(|d| seq.iter().zip(&w).map(|(y, g)| g * y[d]).sum::<f64>() / n)
            .collect();
        for d in 0..2 {
            assert!((st.mean()[d] - mu[d]).abs() < 1e-14);
        }
        for i in 0..2 {
            for j in 0..2 {
                let s: f64 = seq
                    .iter()
                    .zip(&w)
                    .map(|(y, g)| g * (y[i] - mu[i]) * (y[j] - mu[j]))
                    .sum::<f64>()
                    / n
                    + if i == j { e.covariance_floor() } else { 0.0 };
                assert!((st.covariance()[i * 2 + j] - s).abs() < 1e-14);
            }
        }
    }
}
