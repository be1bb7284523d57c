//! Shared test helpers: stub emissions and brute-force enumeration.
#![allow(dead_code)]

use hmm::{Emission, LearnEmission, MStep, RowMatrix};
use rand::Rng;
use rand_distr::StandardNormal;

/// `log(x)` with `log 0 = −∞`.
pub fn ln(x: f64) -> f64 {
    x.ln()
}

/// Log-sum-exp of a slice (all `−∞` gives `−∞`).
pub fn lse(v: &[f64]) -> f64 {
    let m = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Everything brute-force enumeration of all `K^T` paths gives.
pub struct Brute {
    pub log_p: f64,
    /// `T × K`.
    pub gamma: Vec<Vec<f64>>,
    /// `(T−1) × K × K`.
    pub xi: Vec<Vec<Vec<f64>>>,
    pub best_path: Vec<usize>,
    pub best_log_p: f64,
}

/// Enumerates all paths; `log_joint(path)` returns `log p(z, Y)`.
pub fn brute_force(k: usize, t: usize, log_joint: impl Fn(&[usize]) -> f64) -> Brute {
    let n_paths = k.pow(t as u32);
    let mut paths = Vec::with_capacity(n_paths);
    let mut lj = Vec::with_capacity(n_paths);
    for idx in 0..n_paths {
        let mut z = vec![0; t];
        let mut r = idx;
        // Most significant digit = step 0, so paths come in lexicographic order.
        for n in (0..t).rev() {
            z[n] = r % k;
            r /= k;
        }
        lj.push(log_joint(&z));
        paths.push(z);
    }
    let log_p = lse(&lj);
    let mut gamma = vec![vec![0.0; k]; t];
    let mut xi = vec![vec![vec![0.0; k]; k]; t.saturating_sub(1)];
    let mut best = 0;
    for (i, (z, &l)) in paths.iter().zip(&lj).enumerate() {
        let p = (l - log_p).exp();
        for n in 0..t {
            gamma[n][z[n]] += p;
        }
        for n in 0..t.saturating_sub(1) {
            xi[n][z[n]][z[n + 1]] += p;
        }
        if l > lj[best] {
            best = i;
        }
    }
    Brute {
        log_p,
        gamma,
        xi,
        best_path: paths[best].clone(),
        best_log_p: lj[best],
    }
}

/// `log p(z, Y)` from log matrices.
pub fn log_joint_from_matrices(
    log_pi: &[f64],
    log_a: &RowMatrix,
    log_b: &RowMatrix,
    z: &[usize],
) -> f64 {
    let mut l = log_pi[z[0]] + log_b[(0, z[0])];
    for n in 1..z.len() {
        l += log_a[(z[n - 1], z[n])] + log_b[(n, z[n])];
    }
    l
}

/// An autoregressive scalar emission: state `k` emits
/// `y_n = a_k y_{n−1} + b_k + s_k ε_n` (with `y_{−1} = 0`), so the log-likelihood of step `n`
/// depends on observation `n − 1`. Learnable (weighted least squares, the exact M-step).
#[derive(Debug, Clone, PartialEq)]
pub struct ArEmission {
    pub a: Vec<f64>,
    pub b: Vec<f64>,
    pub s: Vec<f64>,
    /// Make the M-step of this state fail (to test the error path).
    pub fail_state: Option<usize>,
    /// Make every M-step return a noise scale 10× too large (a decrease of the objective).
    pub overshoot: bool,
    /// Make every M-step report a solver failure without a point.
    pub solver_fails: bool,
}

#[derive(Debug, thiserror::Error)]
#[error("ar stub failed for state {state}")]
pub struct ArError {
    pub state: usize,
}

impl ArEmission {
    pub fn new(a: Vec<f64>, b: Vec<f64>, s: Vec<f64>) -> Self {
        ArEmission {
            a,
            b,
            s,
            fail_state: None,
            overshoot: false,
            solver_fails: false,
        }
    }

    /// `log N(y; a prev + b, s²)` computed directly (for brute-force checks).
    pub fn log_density(&self, k: usize, prev: f64, y: f64) -> f64 {
        let r = (y - self.a[k] * prev - self.b[k]) / self.s[k];
        -0.5 * (2.0 * std::f64::consts::PI).ln() - self.s[k].ln() - 0.5 * r * r
    }
}

/// Weighted sums per state: Σγ, Σγx, Σγx², Σγy, Σγxy, Σγy² with x = y_{n−1}.
#[derive(Debug, Clone)]
pub struct ArStats(pub Vec<[f64; 6]>);

impl Emission for ArEmission {
    type Sequence = [f64];
    type SequenceBuf = Vec<f64>;
    type Observation = f64;
    type Error = ArError;

    fn n_states(&self) -> usize {
        self.a.len()
    }

    fn n_steps(&self, sequence: &[f64]) -> usize {
        sequence.len()
    }

    fn log_likelihoods(&self, sequence: &[f64], out: &mut RowMatrix) -> Result<(), ArError> {
        let mut prev = 0.0;
        for (n, &y) in sequence.iter().enumerate() {
            for k in 0..self.a.len() {
                out[(n, k)] = self.log_density(k, prev, y);
            }
            prev = y;
        }
        Ok(())
    }

    fn sample<R: Rng + ?Sized>(
        &self,
        state: usize,
        previous: Option<&f64>,
        rng: &mut R,
    ) -> Result<f64, ArError> {
        let prev = previous.copied().unwrap_or(0.0);
        let e: f64 = rng.sample(StandardNormal);
        Ok(self.a[state] * prev + self.b[state] + self.s[state] * e)
    }

    fn assemble_sequence(&self, observations: Vec<f64>) -> Result<Vec<f64>, ArError> {
        Ok(observations)
    }

    fn n_free_params(&self) -> usize {
        3 * self.a.len()
    }
}

impl LearnEmission for ArEmission {
    type InitOptions = ();
    type Stats = ArStats;
    type StateParams = (f64, f64, f64);

    fn initialize<R: Rng + ?Sized>(
        _options: &(),
        sequences: &[&[f64]],
        n_states: usize,
        rng: &mut R,
    ) -> Result<Self, ArError> {
        let all: Vec<f64> = sequences.iter().flat_map(|s| s.iter().copied()).collect();
        let sd = {
            let m = all.iter().sum::<f64>() / all.len() as f64;
            (all.iter().map(|y| (y - m) * (y - m)).sum::<f64>() / all.len() as f64).sqrt()
        };
        let a = (0..n_states).map(|_| rng.random_range(-0.5..0.5)).collect();
        let b = (0..n_states)
            .map(|_| all[rng.random_range(0..all.len())])
            .collect();
        let s = vec![sd.max(1e-3); n_states];
        Ok(ArEmission::new(a, b, s))
    }

    fn new_stats(&self) -> ArStats {
        ArStats(vec![[0.0; 6]; self.a.len()])
    }

    fn accumulate(
        &self,
        stats: &mut ArStats,
        sequence: &[f64],
        gamma: &RowMatrix,
        _log_likelihoods: &RowMatrix,
    ) -> Result<(), ArError> {
        let mut prev = 0.0;
        for (n, &y) in sequence.iter().enumerate() {
            for (k, st) in stats.0.iter_mut().enumerate() {
                let g = gamma[(n, k)];
                st[0] += g;
                st[1] += g * prev;
                st[2] += g * prev * prev;
                st[3] += g * y;
                st[4] += g * prev * y;
                st[5] += g * y * y;
            }
            prev = y;
        }
        Ok(())
    }

    fn merge_stats(&self, total: &mut ArStats, part: ArStats) {
        for (t, p) in total.0.iter_mut().zip(&part.0) {
            for i in 0..6 {
                t[i] += p[i];
            }
        }
    }

    fn m_step_state(
        &self,
        state: usize,
        stats: &ArStats,
    ) -> Result<MStep<(f64, f64, f64)>, ArError> {
        if self.fail_state == Some(state) {
            return Err(ArError { state });
        }
        if self.solver_fails {
            return Ok(MStep::SolverFailed {
                params: None,
                reason: "stub solver gave up".into(),
            });
        }
        let [n, sx, sxx, sy, sxy, syy] = stats.0[state];
        // Solve [[sxx, sx], [sx, n]] (a, b) = (sxy, sy).
        let det = sxx * n - sx * sx;
        if det.is_nan() || det <= 1e-12 * (sxx * n).max(1e-300) {
            return Ok(MStep::Keep);
        }
        let a = (sxy * n - sx * sy) / det;
        let b = (sxx * sy - sx * sxy) / det;
        // Σγ (y − a x − b)²
        let rss = syy + a * a * sxx + b * b * n - 2.0 * a * sxy - 2.0 * b * sy + 2.0 * a * b * sx;
        let var = (rss / n).max(1e-12);
        let scale = if self.overshoot { 10.0 } else { 1.0 };
        Ok(MStep::Update((a, b, scale * var.sqrt())))
    }

    fn set_state(&mut self, state: usize, (a, b, s): (f64, f64, f64)) -> Result<(), ArError> {
        self.a[state] = a;
        self.b[state] = b;
        self.s[state] = s;
        Ok(())
    }
}

/// A categorical emission over symbols `0..M` (probability table `K × M`), for impossible
/// observations. Observations must be valid symbols.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteEmission {
    pub probs: Vec<Vec<f64>>,
}

#[derive(Debug, thiserror::Error)]
#[error("symbol {symbol} at step {step} is out of range")]
pub struct SymbolError {
    pub step: usize,
    pub symbol: usize,
}

impl Emission for DiscreteEmission {
    type Sequence = [usize];
    type SequenceBuf = Vec<usize>;
    type Observation = usize;
    type Error = SymbolError;

    fn n_states(&self) -> usize {
        self.probs.len()
    }

    fn n_steps(&self, sequence: &[usize]) -> usize {
        sequence.len()
    }

    fn log_likelihoods(&self, sequence: &[usize], out: &mut RowMatrix) -> Result<(), SymbolError> {
        for (n, &y) in sequence.iter().enumerate() {
            for (k, p) in self.probs.iter().enumerate() {
                let &v = p.get(y).ok_or(SymbolError { step: n, symbol: y })?;
                out[(n, k)] = v.ln();
            }
        }
        Ok(())
    }

    fn sample<R: Rng + ?Sized>(
        &self,
        state: usize,
        _previous: Option<&usize>,
        rng: &mut R,
    ) -> Result<usize, SymbolError> {
        let u: f64 = rng.random();
        let mut c = 0.0;
        for (i, &p) in self.probs[state].iter().enumerate() {
            c += p;
            if u < c {
                return Ok(i);
            }
        }
        Ok(self.probs[state].len() - 1)
    }

    fn assemble_sequence(&self, observations: Vec<usize>) -> Result<Vec<usize>, SymbolError> {
        Ok(observations)
    }

    fn n_free_params(&self) -> usize {
        self.probs.len() * (self.probs[0].len() - 1)
    }
}

/// A random stochastic vector of length `k` with entries bounded away from 0.
pub fn random_stochastic<R: Rng + ?Sized>(k: usize, rng: &mut R) -> Vec<f64> {
    let v: Vec<f64> = (0..k).map(|_| rng.random_range(0.05..1.0)).collect();
    let s: f64 = v.iter().sum();
    v.into_iter().map(|x| x / s).collect()
}

/// A random `k × k` stochastic matrix.
pub fn random_transition<R: Rng + ?Sized>(k: usize, rng: &mut R) -> RowMatrix {
    let rows: Vec<Vec<f64>> = (0..k).map(|_| random_stochastic(k, rng)).collect();
    RowMatrix::from_rows(&rows).unwrap()
}
