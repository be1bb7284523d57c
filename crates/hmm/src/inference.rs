//! Forward–backward and Viterbi as free functions over log matrices.
//!
//! All routines take
//! - `log_initial`: `log π`, length `K`;
//! - `log_transition`: `log A`, `K × K`, row `j` = from-state `j`;
//! - `log_emission`: `log p(y_n | z_n = k, y_{<n})`, `n_steps × K` (one row per step),
//!
//! and work in log space. Zero probabilities are `−∞` and valid everywhere.
//!
//! # Formula
//! One numerical path: the log-space recursions with a per-step max shift inside the
//! log-sum-exp. With `m = max_j α_{n−1}(j)` and the linear `A = exp(log A)` computed once,
//!
//! ```text
//! α_0(k) = log π_k + log b_0(k)
//! α_n(k) = log b_n(k) + m + log Σ_j exp(α_{n−1}(j) − m) A_jk
//! log p(Y) = logsumexp_k α_{T−1}(k)
//! β_{T−1}(k) = 0
//! β_{n−1}(j) = c + log Σ_k A_jk w_k,   w_k = exp(log b_n(k) + β_n(k) − c),   c = max_k(log b_n(k) + β_n(k))
//! γ_n(k) = exp(α_n(k) + β_n(k) − log p(Y))
//! ξ_{n−1}(j, k) = γ_{n−1}(j) · A_jk w_k / Σ_k' A_jk' w_k'
//! ```
//!
//! The shifts are always finite (a shift of `−∞` means the sequence is impossible, reported as
//! [`HmmError::ImpossibleObservation`]), so `−∞ − (−∞)` never occurs and no NaN can arise.
//! `γ_n` is normalised per step (so rows sum to 1 to rounding even when `|log p(Y)|` is
//! large), and `ξ` is computed as the posterior of `z_{n−1}` times the conditional
//! distribution of `z_n` given `z_{n−1}` and the future.
//!
//! **Range guard.** A sum `Σ_j exp(α_{n−1}(j) − m) A_jk` (or its backward analogue) below
//! `1e-290` may have lost terms that fell outside `exp`'s range although they matter (sparse
//! `A`, log-likelihoods differing by more than ~700 between states). Such an entry is
//! recomputed as an ordinary log-sum-exp with its own maximum,
//! `log b_n(k) + logsumexp_j(α_{n−1}(j) + log A_jk)`: the same log-space recursion with a
//! finer shift, used only where needed (e.g. for not-yet-reachable states of a
//! left-to-right model), so the results stay exact to rounding over any dynamic range.
//!
//! Errors name sequence 0 (these functions see one sequence); methods of
//! [`Hmm`](crate::Hmm) that take many sequences report the right index.

use crate::{HmmError, Operand, RowMatrix};

/// Which pairwise posteriors `ξ_n(j, k) = p(z_n = j, z_{n+1} = k | Y)` to compute.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pairwise {
    /// None (only `log p(Y)` and `γ`).
    None,
    /// Their sum over steps, `Σ_n ξ_n` (`K × K`), as EM needs.
    #[default]
    Summed,
    /// The sum and every step's `ξ_n` (an `(n_steps − 1) × K²` matrix).
    PerStep,
}

/// Result of [`forward_backward`].
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct Posteriors {
    /// `log p(Y)`.
    pub log_likelihood: f64,
    /// `γ_n(k) = p(z_n = k | Y)`, `n_steps × K` (each row sums to 1 up to rounding).
    pub gamma: RowMatrix,
    /// `Σ_{n=0}^{T−2} ξ_n(j, k)`, `K × K` (row = from-state), unless [`Pairwise::None`].
    pub xi_sum: Option<RowMatrix>,
    /// Per-step `ξ_n` with [`Pairwise::PerStep`]: an `(n_steps − 1) × K²` matrix whose row `n`
    /// holds `ξ_n(j, k) = p(z_n = j, z_{n+1} = k | Y)` at column `j·K + k`.
    pub xi: Option<RowMatrix>,
}

/// Result of [`viterbi`].
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub struct ViterbiPath {
    /// The most probable state path, one state per step.
    pub states: Vec<usize>,
    /// Its joint log-probability `log p(z*, Y)`.
    pub log_probability: f64,
}

/// Checks shapes and values; returns `K`.
fn check(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_emission: &RowMatrix,
) -> Result<usize, HmmError> {
    let k = log_initial.len();
    if k == 0 {
        return Err(HmmError::NoStates);
    }
    if log_transition.rows() != log_transition.cols() {
        return Err(HmmError::NotSquare {
            rows: log_transition.rows(),
            cols: log_transition.cols(),
        });
    }
    if log_transition.rows() != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::TransitionMatrix,
            expected: k,
            found: log_transition.rows(),
        });
    }
    if log_emission.cols() != k {
        return Err(HmmError::StateCountMismatch {
            operand: Operand::EmissionLogLikelihoods,
            expected: k,
            found: log_emission.cols(),
        });
    }
    if log_emission.rows() == 0 {
        return Err(HmmError::EmptySequence { sequence: 0 });
    }
    for (state, &v) in log_initial.iter().enumerate() {
        if v.is_nan() || v > 0.0 {
            return Err(HmmError::InvalidInitialProbability {
                state,
                value: v.exp(),
            });
        }
    }
    for (i, &v) in log_transition.as_slice().iter().enumerate() {
        if v.is_nan() || v > 0.0 {
            return Err(HmmError::InvalidTransitionProbability {
                row: i / k,
                column: i % k,
                value: v.exp(),
            });
        }
    }
    check_log_emission(log_emission)?;
    Ok(k)
}

/// NaN or `+∞` in an emission matrix is an error (`−∞` is fine).
pub(crate) fn check_log_emission(log_emission: &RowMatrix) -> Result<(), HmmError> {
    // Fast vectorisable scan first; locate the culprit only on failure.
    let ok = log_emission
        .as_slice()
        .iter()
        .fold(true, |ok, &v| ok & (v < f64::INFINITY));
    if ok {
        return Ok(());
    }
    let k = log_emission.cols();
    for (i, &v) in log_emission.as_slice().iter().enumerate() {
        if v.is_nan() || v == f64::INFINITY {
            return Err(HmmError::NonFiniteLogLikelihood {
                sequence: 0,
                step: i / k,
                state: i % k,
                value: v,
            });
        }
    }
    Ok(())
}

#[inline]
fn max_of(v: &[f64]) -> f64 {
    v.iter()
        .fold(f64::NEG_INFINITY, |m, &x| if x > m { x } else { m })
}

/// Below this, a sum computed with the per-step shift may have lost terms that underflowed
/// (each below `f64::MIN_POSITIVE`); the entry is then recomputed with its own shift.
const RANGE_GUARD: f64 = 1e-290;

/// `log Σ_i exp(x_i)` with its own max shift (`−∞` if every term is `−∞`).
fn log_sum_exp_iter(terms: impl Iterator<Item = f64> + Clone) -> f64 {
    let m = terms.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + terms.map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// The transition matrix in both forms: `a = exp(log_a)`, both `K × K` row-major.
#[derive(Clone, Copy)]
pub(crate) struct Transitions<'a> {
    pub(crate) a: &'a [f64],
    pub(crate) log_a: &'a [f64],
}

/// One forward step: `next(k) = log_b(k) + m + log Σ_j exp(prev(j) − m) A_jk`, with `m` the
/// (finite) maximum of `prev`. Returns the maximum of `next`.
#[inline]
fn forward_step(
    prev: &[f64],
    m: f64,
    tr: Transitions<'_>,
    log_b: &[f64],
    next: &mut [f64],
    p: &mut [f64],
    s: &mut [f64],
) -> f64 {
    let k = prev.len();
    for (pj, &x) in p.iter_mut().zip(prev) {
        *pj = (x - m).exp();
    }
    s.fill(0.0);
    for (j, &pj) in p.iter().enumerate() {
        let row = &tr.a[j * k..(j + 1) * k];
        for (sk, &ajk) in s.iter_mut().zip(row) {
            *sk += pj * ajk;
        }
    }
    let mut mx = f64::NEG_INFINITY;
    for (kk, ((nk, &sk), &bk)) in next.iter_mut().zip(s.iter()).zip(log_b).enumerate() {
        let v = if sk >= RANGE_GUARD || bk == f64::NEG_INFINITY {
            bk + m + sk.ln()
        } else {
            // Rare: the state is reachable only through terms far below the step's maximum
            // (or not at all); shift this entry by its own maximum.
            bk + log_sum_exp_iter((0..k).map(|j| prev[j] + tr.log_a[j * k + kk]))
        };
        *nk = v;
        if v > mx {
            mx = v;
        }
    }
    mx
}

/// Writes `exp(x − max)` normalised to sum 1 into `out`; returns `false` if every `x` is
/// `−∞`.
#[inline]
fn normalised_exp(x: impl Iterator<Item = f64> + Clone, out: &mut [f64]) -> bool {
    let m = x.clone().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return false;
    }
    let mut sum = 0.0;
    for (o, v) in out.iter_mut().zip(x) {
        *o = (v - m).exp();
        sum += *o;
    }
    let inv = 1.0 / sum;
    for o in out.iter_mut() {
        *o *= inv;
    }
    true
}

/// The forward pass into `alpha` (`n_steps × K`, row-major). Returns `log p(Y)` or the first
/// impossible step.
fn forward(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
    alpha: &mut [f64],
) -> Result<f64, usize> {
    let k = log_initial.len();
    let t = log_emission.rows();
    let mut p = vec![0.0; k];
    let mut s = vec![0.0; k];
    let mut m = f64::NEG_INFINITY;
    for ((ak, &pk), &bk) in alpha[..k]
        .iter_mut()
        .zip(log_initial)
        .zip(log_emission.row(0))
    {
        *ak = pk + bk;
        if *ak > m {
            m = *ak;
        }
    }
    if m == f64::NEG_INFINITY {
        return Err(0);
    }
    for n in 1..t {
        let (done, rest) = alpha.split_at_mut(n * k);
        let prev = &done[(n - 1) * k..];
        let next = &mut rest[..k];
        m = forward_step(prev, m, tr, log_emission.row(n), next, &mut p, &mut s);
        if m == f64::NEG_INFINITY {
            return Err(n);
        }
    }
    Ok(log_sum_exp_iter(alpha[(t - 1) * k..].iter().copied()))
}

/// The forward pass keeping only the current row (for `log p(Y)` alone).
fn forward_rolling(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
) -> Result<f64, usize> {
    forward_rolling_steps(log_initial, tr, log_emission, None)
}

/// The rolling forward pass; with `steps`, pushes `log p(y_0..=y_n)` after every step.
fn forward_rolling_steps(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
    mut steps: Option<&mut Vec<f64>>,
) -> Result<f64, usize> {
    let k = log_initial.len();
    let mut prev: Vec<f64> = log_initial
        .iter()
        .zip(log_emission.row(0))
        .map(|(p, b)| p + b)
        .collect();
    let mut next = vec![0.0; k];
    let mut p = vec![0.0; k];
    let mut s = vec![0.0; k];
    let mut m = max_of(&prev);
    if m == f64::NEG_INFINITY {
        return Err(0);
    }
    if let Some(v) = steps.as_deref_mut() {
        v.push(log_sum_exp_iter(prev.iter().copied()));
    }
    for n in 1..log_emission.rows() {
        m = forward_step(&prev, m, tr, log_emission.row(n), &mut next, &mut p, &mut s);
        if m == f64::NEG_INFINITY {
            return Err(n);
        }
        std::mem::swap(&mut prev, &mut next);
        if let Some(v) = steps.as_deref_mut() {
            v.push(log_sum_exp_iter(prev.iter().copied()));
        }
    }
    Ok(log_sum_exp_iter(prev.iter().copied()))
}

/// The backward pass. `alpha_gamma` holds `α` on entry and `γ` on exit. Returns the step at
/// which the backward recursion found no possible continuation (only reachable through
/// inconsistent inputs; reported as an impossible sequence).
fn backward(
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
    alpha_gamma: &mut [f64],
    mut xi_sum: Option<&mut [f64]>,
    mut xi_steps: Option<&mut [f64]>,
) -> Result<(), usize> {
    let k = log_emission.cols();
    let t = log_emission.rows();
    let (a, log_a) = (tr.a, tr.log_a);
    let mut beta = vec![0.0; k];
    let mut beta_prev = vec![0.0; k];
    let mut lbb = vec![0.0; k];
    let mut w = vec![0.0; k];
    let mut r = vec![0.0; k];
    let mut g = vec![0.0; k];
    {
        let last = &mut alpha_gamma[(t - 1) * k..];
        let x: Vec<f64> = last.to_vec();
        if !normalised_exp(x.iter().copied(), last) {
            return Err(t - 1);
        }
    }
    for n in (1..t).rev() {
        // lbb_k = log b_n(k) + β_n(k); c its maximum.
        for ((l, &b), &be) in lbb.iter_mut().zip(log_emission.row(n)).zip(&beta) {
            *l = b + be;
        }
        let c = max_of(&lbb);
        if c == f64::NEG_INFINITY {
            return Err(n);
        }
        for (wk, &l) in w.iter_mut().zip(&lbb) {
            *wk = (l - c).exp();
        }
        for (j, (rj, bp)) in r.iter_mut().zip(beta_prev.iter_mut()).enumerate() {
            let row = &a[j * k..(j + 1) * k];
            *rj = row.iter().zip(&w).map(|(x, y)| x * y).sum::<f64>();
            *bp = if *rj >= RANGE_GUARD {
                c + rj.ln()
            } else {
                // Rare: every continuation from j is far below the step's maximum (or
                // impossible); shift this entry by its own maximum.
                log_sum_exp_iter((0..k).map(|kk| log_a[j * k + kk] + lbb[kk]))
            };
        }
        // γ_{n−1} ∝ exp(α_{n−1} + β_{n−1}), normalised per step.
        let g_row = &mut alpha_gamma[(n - 1) * k..n * k];
        if !normalised_exp(g_row.iter().zip(&beta_prev).map(|(x, y)| x + y), &mut g) {
            return Err(n - 1);
        }
        g_row.copy_from_slice(&g);
        std::mem::swap(&mut beta, &mut beta_prev);
        let Some(sum) = xi_sum.as_deref_mut() else {
            continue;
        };
        // ξ_{n−1}(j, k) = γ_{n−1}(j) · A_jk exp(lbb_k) / exp(β_{n−1}(j)).
        let mut step = xi_steps
            .as_deref_mut()
            .map(|x| &mut x[(n - 1) * k * k..n * k * k]);
        for j in 0..k {
            let gj = g[j];
            if gj == 0.0 {
                continue;
            }
            let out = &mut sum[j * k..(j + 1) * k];
            let mut st = step.as_deref_mut().map(|s| &mut s[j * k..(j + 1) * k]);
            if r[j] >= RANGE_GUARD {
                // γ/r ≤ 1/RANGE_GUARD is finite and A_jk w_k ≤ r: no overflow, no NaN.
                let f = gj / r[j];
                let row = &a[j * k..(j + 1) * k];
                match st.as_deref_mut() {
                    None => {
                        for ((o, &ajk), &wk) in out.iter_mut().zip(row).zip(&w) {
                            *o += f * ajk * wk;
                        }
                    }
                    Some(st) => {
                        for (((o, s), &ajk), &wk) in out.iter_mut().zip(st).zip(row).zip(&w) {
                            let v = f * ajk * wk;
                            *s = v;
                            *o += v;
                        }
                    }
                }
            } else {
                // β_{n−1}(j) is finite here since γ_{n−1}(j) > 0.
                let bj = beta[j];
                for kk in 0..k {
                    let v = gj * (log_a[j * k + kk] + lbb[kk] - bj).exp();
                    out[kk] += v;
                    if let Some(st) = st.as_deref_mut() {
                        st[kk] = v;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Forward–backward over one sequence: `log p(Y)`, the posteriors `γ` and, as asked, the
/// pairwise posteriors `ξ` (see the module documentation for the recursions).
///
/// Shapes: `log_initial` has `K` entries, `log_transition` is `K × K`, `log_emission` is
/// `n_steps × K`; the output `γ` is `n_steps × K`.
///
/// # Errors
/// - [`HmmError::NoStates`], [`HmmError::NotSquare`], [`HmmError::StateCountMismatch`] on
///   inconsistent shapes;
/// - [`HmmError::InvalidInitialProbability`], [`HmmError::InvalidTransitionProbability`] if a
///   log-probability is NaN or positive;
/// - [`HmmError::EmptySequence`] if `log_emission` has no row;
/// - [`HmmError::NonFiniteLogLikelihood`] if an emission entry is NaN or `+∞`;
/// - [`HmmError::ImpossibleObservation`] if `p(Y) = 0`, naming the first step at which every
///   forward probability vanishes.
pub fn forward_backward(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_emission: &RowMatrix,
    pairwise: Pairwise,
) -> Result<Posteriors, HmmError> {
    check(log_initial, log_transition, log_emission)?;
    let a = log_transition.map(f64::exp);
    let tr = Transitions {
        a: a.as_slice(),
        log_a: log_transition.as_slice(),
    };
    forward_backward_unchecked(log_initial, tr, log_emission, pairwise)
}

/// Forward–backward with validated inputs.
pub(crate) fn forward_backward_unchecked(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
    pairwise: Pairwise,
) -> Result<Posteriors, HmmError> {
    let k = log_initial.len();
    let t = log_emission.rows();
    let impossible = |step| HmmError::ImpossibleObservation { sequence: 0, step };
    let mut alpha = vec![0.0; t * k];
    let log_p = forward(log_initial, tr, log_emission, &mut alpha).map_err(impossible)?;
    let mut xi_sum = match pairwise {
        Pairwise::None => None,
        _ => Some(vec![0.0; k * k]),
    };
    let mut xi = match pairwise {
        Pairwise::PerStep => Some(vec![0.0; (t - 1) * k * k]),
        _ => None,
    };
    backward(
        tr,
        log_emission,
        &mut alpha,
        xi_sum.as_deref_mut(),
        xi.as_deref_mut(),
    )
    .map_err(impossible)?;
    let sized = |rows, cols, data| RowMatrix::from_vec(rows, cols, data).expect("sized above");
    Ok(Posteriors {
        log_likelihood: log_p,
        gamma: sized(t, k, alpha),
        xi_sum: xi_sum.map(|d| sized(k, k, d)),
        xi: xi.map(|d| sized(t - 1, k * k, d)),
    })
}

/// `log p(Y)` by the forward pass alone (the same recursion as [`forward_backward`], keeping
/// one row).
///
/// # Errors
/// As [`forward_backward`].
pub fn log_likelihood(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_emission: &RowMatrix,
) -> Result<f64, HmmError> {
    check(log_initial, log_transition, log_emission)?;
    let a = log_transition.map(f64::exp);
    let tr = Transitions {
        a: a.as_slice(),
        log_a: log_transition.as_slice(),
    };
    log_likelihood_unchecked(log_initial, tr, log_emission)
}

pub(crate) fn log_likelihood_unchecked(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
) -> Result<f64, HmmError> {
    forward_rolling(log_initial, tr, log_emission)
        .map_err(|step| HmmError::ImpossibleObservation { sequence: 0, step })
}

/// The log-likelihood of every step given the steps before it,
/// `log p(y_n | y_0, …, y_{n−1})` (`log p(y_0)` for the first), by the forward pass of
/// [`log_likelihood`]. The entries sum to `log p(Y)` up to rounding.
///
/// # Errors
/// As [`forward_backward`].
pub fn step_log_likelihoods(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_emission: &RowMatrix,
) -> Result<Vec<f64>, HmmError> {
    check(log_initial, log_transition, log_emission)?;
    let a = log_transition.map(f64::exp);
    let tr = Transitions {
        a: a.as_slice(),
        log_a: log_transition.as_slice(),
    };
    step_log_likelihoods_unchecked(log_initial, tr, log_emission)
}

pub(crate) fn step_log_likelihoods_unchecked(
    log_initial: &[f64],
    tr: Transitions<'_>,
    log_emission: &RowMatrix,
) -> Result<Vec<f64>, HmmError> {
    let mut prefix = Vec::with_capacity(log_emission.rows());
    forward_rolling_steps(log_initial, tr, log_emission, Some(&mut prefix))
        .map_err(|step| HmmError::ImpossibleObservation { sequence: 0, step })?;
    let mut out = Vec::with_capacity(prefix.len());
    let mut before = 0.0;
    for &p in &prefix {
        out.push(p - before);
        before = p;
    }
    Ok(out)
}

/// The Viterbi path: the state sequence maximising `log p(z, Y)`, and that maximum.
///
/// # Formula
/// `δ_0(k) = log π_k + log b_0(k)`,
/// `δ_n(k) = log b_n(k) + max_j (δ_{n−1}(j) + log A_jk)`, then backtracking. Only additions
/// and comparisons: `−∞` entries need no special care.
///
/// # Ties
/// Deterministic: among equal scores the **lowest state index** wins, both for the last state
/// and for every back-pointer. The returned path is thus, among the paths the recursion finds
/// optimal, the smallest when compared from the last step backwards.
///
/// # Errors
/// As [`forward_backward`].
pub fn viterbi(
    log_initial: &[f64],
    log_transition: &RowMatrix,
    log_emission: &RowMatrix,
) -> Result<ViterbiPath, HmmError> {
    check(log_initial, log_transition, log_emission)?;
    viterbi_unchecked(log_initial, log_transition.as_slice(), log_emission)
}

pub(crate) fn viterbi_unchecked(
    log_initial: &[f64],
    log_a: &[f64],
    log_emission: &RowMatrix,
) -> Result<ViterbiPath, HmmError> {
    let k = log_initial.len();
    let t = log_emission.rows();
    let impossible = |step| HmmError::ImpossibleObservation { sequence: 0, step };
    let mut back = vec![0usize; t * k];
    let mut delta: Vec<f64> = log_initial
        .iter()
        .zip(log_emission.row(0))
        .map(|(p, b)| p + b)
        .collect();
    if max_of(&delta) == f64::NEG_INFINITY {
        return Err(impossible(0));
    }
    let mut best = vec![0.0; k];
    for n in 1..t {
        best.fill(f64::NEG_INFINITY);
        let bp = &mut back[n * k..(n + 1) * k];
        bp.fill(0);
        for (j, &dj) in delta.iter().enumerate() {
            let row = &log_a[j * k..(j + 1) * k];
            for ((bk, pk), &ajk) in best.iter_mut().zip(bp.iter_mut()).zip(row) {
                let v = dj + ajk;
                // Strict `>` with `j` increasing: ties go to the lowest predecessor.
                if v > *bk {
                    *bk = v;
                    *pk = j;
                }
            }
        }
        let mut mx = f64::NEG_INFINITY;
        for ((d, &bk), &lb) in delta.iter_mut().zip(&best).zip(log_emission.row(n)) {
            *d = bk + lb;
            if *d > mx {
                mx = *d;
            }
        }
        if mx == f64::NEG_INFINITY {
            return Err(impossible(n));
        }
    }
    let mut last = 0;
    for (i, &d) in delta.iter().enumerate() {
        if d > delta[last] {
            last = i;
        }
    }
    let log_probability = delta[last];
    let mut states = vec![0usize; t];
    states[t - 1] = last;
    for n in (1..t).rev() {
        states[n - 1] = back[n * k + states[n]];
    }
    Ok(ViterbiPath {
        states,
        log_probability,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ln(m: &[Vec<f64>]) -> RowMatrix {
        RowMatrix::from_rows(m).unwrap().map(f64::ln)
    }

    /// The textbook two-state example (Rabiner-style numbers computed by hand).
    #[test]
    fn two_state_by_hand() {
        let pi = [0.6f64.ln(), 0.4f64.ln()];
        let a = ln(&[vec![0.7, 0.3], vec![0.4, 0.6]]);
        // Emission probabilities of the observed symbols for 3 steps.
        let b = ln(&[vec![0.5, 0.1], vec![0.4, 0.3], vec![0.1, 0.6]]);
        // Forward by hand.
        let a0 = [0.6 * 0.5, 0.4 * 0.1];
        let a1 = [
            (a0[0] * 0.7 + a0[1] * 0.4) * 0.4,
            (a0[0] * 0.3 + a0[1] * 0.6) * 0.3,
        ];
        let a2 = [
            (a1[0] * 0.7 + a1[1] * 0.4) * 0.1,
            (a1[0] * 0.3 + a1[1] * 0.6) * 0.6,
        ];
        let p: f64 = a2[0] + a2[1];
        let post = forward_backward(&pi, &a, &b, Pairwise::PerStep).unwrap();
        assert!((post.log_likelihood - p.ln()).abs() < 1e-14);
        assert!((log_likelihood(&pi, &a, &b).unwrap() - p.ln()).abs() < 1e-14);
        for row in post.gamma.iter_rows() {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-14);
        }
        let xs = post.xi_sum.unwrap();
        assert!((xs.as_slice().iter().sum::<f64>() - 2.0).abs() < 1e-14);
    }

    #[test]
    fn impossible_and_nan() {
        let pi = [0.5f64.ln(), 0.5f64.ln()];
        let a = ln(&[vec![0.5, 0.5], vec![0.5, 0.5]]);
        let b = RowMatrix::from_rows(&[vec![0.0, 0.0], vec![f64::NEG_INFINITY; 2]]).unwrap();
        assert!(matches!(
            forward_backward(&pi, &a, &b, Pairwise::Summed),
            Err(HmmError::ImpossibleObservation {
                sequence: 0,
                step: 1
            })
        ));
        assert!(matches!(
            viterbi(&pi, &a, &b),
            Err(HmmError::ImpossibleObservation {
                sequence: 0,
                step: 1
            })
        ));
        let b = RowMatrix::from_rows(&[vec![0.0, f64::NAN]]).unwrap();
        assert!(matches!(
            log_likelihood(&pi, &a, &b),
            Err(HmmError::NonFiniteLogLikelihood {
                step: 0,
                state: 1,
                ..
            })
        ));
        let b = RowMatrix::zeros(0, 2);
        assert!(matches!(
            viterbi(&pi, &a, &b),
            Err(HmmError::EmptySequence { sequence: 0 })
        ));
    }

    #[test]
    fn viterbi_ties_go_to_lowest_index() {
        let pi = [0.5f64.ln(), 0.5f64.ln()];
        let a = ln(&[vec![0.5, 0.5], vec![0.5, 0.5]]);
        let b = RowMatrix::zeros(4, 2);
        let path = viterbi(&pi, &a, &b).unwrap();
        assert_eq!(path.states, vec![0, 0, 0, 0]);
        assert!((path.log_probability - 4.0 * 0.5f64.ln()).abs() < 1e-14);
    }
}
