//! Gaussian-process utilities: Cholesky with reported jitter, log-densities (of one vector, of
//! many, and from sufficient statistics with the gradient), conditioning, prediction, sampling.
//!
//! All matrices are dense `faer` matrices; vectors are slices in the layout of the covariance
//! they belong to.

use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, MatRef, Par};
use rand::Rng;
use rand_distr::StandardNormal;

use crate::error::KernelError;
use crate::kernel::{KernelEval, Layout, add_noise};
use crate::params::{LfmParams, NoiseVar};

/// `ln 2π`.
pub(crate) const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Jitter schedule of [`Cholesky::with_jitter`]: relative to the mean diagonal, ×10 per try.
const JITTER_START: f64 = 1e-12;

/// The Cholesky factorisation `K = L Lᵀ` of a symmetric positive-definite matrix, possibly of
/// `K + jitter·I` (the jitter used is reported by [`Cholesky::jitter`]).
#[derive(Debug, Clone)]
pub struct Cholesky {
    l: Mat<f64>,
    jitter: f64,
    log_det: f64,
}

impl Cholesky {
    /// Factorises `k` exactly (no jitter). Only the lower triangle is read.
    ///
    /// # Errors
    /// [`KernelError::NotPositiveDefinite`] when a pivot is not positive,
    /// [`KernelError::ShapeMismatch`] when `k` is not square.
    pub fn new(k: MatRef<'_, f64>) -> Result<Self, KernelError> {
        Self::with_jitter(k, 0.0)
    }

    /// Factorises `k`, adding `jitter·I` if needed: first none, then `1e-12`, `1e-11`, … times
    /// the mean diagonal, up to `max_rel_jitter` times the mean diagonal.
    ///
    /// A fit must keep the objective fixed between iterations, so callers that need a
    /// constant jitter should factor once with this function and reuse [`Cholesky::jitter`]
    /// through [`Cholesky::with_fixed_jitter`].
    ///
    /// # Errors
    /// As [`Cholesky::new`].
    pub fn with_jitter(k: MatRef<'_, f64>, max_rel_jitter: f64) -> Result<Self, KernelError> {
        check_square(k)?;
        let n = k.nrows();
        let mean_diag = if n == 0 {
            0.0
        } else {
            (0..n).map(|i| k[(i, i)]).sum::<f64>() / n as f64
        };
        let mut jitter = 0.0;
        loop {
            match Self::with_fixed_jitter(k, jitter) {
                Ok(c) => return Ok(c),
                Err(KernelError::NotPositiveDefinite { pivot, .. }) => {
                    let next = if jitter == 0.0 {
                        JITTER_START * mean_diag.abs()
                    } else {
                        jitter * 10.0
                    };
                    if next <= 0.0 || !next.is_finite() || next > max_rel_jitter * mean_diag.abs() {
                        return Err(KernelError::NotPositiveDefinite {
                            size: n,
                            pivot,
                            max_jitter: jitter,
                        });
                    }
                    jitter = next;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Factorises `k + jitter·I` with the given jitter (which may be 0).
    ///
    /// # Errors
    /// As [`Cholesky::new`].
    pub fn with_fixed_jitter(k: MatRef<'_, f64>, jitter: f64) -> Result<Self, KernelError> {
        check_square(k)?;
        let n = k.nrows();
        // the lower triangle, checked, copied and factorised in place
        let mut l = Mat::<f64>::zeros(n, n);
        for j in 0..n {
            for i in j..n {
                let v = k[(i, j)];
                if !v.is_finite() {
                    return Err(KernelError::NonFinite {
                        name: "covariance",
                        index: i * n + j,
                        value: v,
                    });
                }
                l[(i, j)] = v;
            }
            if jitter != 0.0 {
                l[(j, j)] += jitter;
            }
        }
        let par = faer::get_global_parallelism();
        let mut mem = faer::dyn_stack::MemBuffer::new(
            faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                n,
                par,
                Default::default(),
            ),
        );
        faer::linalg::cholesky::llt::factor::cholesky_in_place(
            l.as_mut(),
            Default::default(),
            par,
            faer::dyn_stack::MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|e| match e {
            faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => {
                KernelError::NotPositiveDefinite {
                    size: n,
                    pivot: index,
                    max_jitter: jitter,
                }
            }
        })?;
        for j in 1..n {
            for i in 0..j {
                l[(i, j)] = 0.0;
            }
        }
        let log_det = 2.0 * (0..n).map(|i| l[(i, i)].ln()).sum::<f64>();
        Ok(Self { l, jitter, log_det })
    }

    /// The jitter added to the diagonal (0 when none was needed).
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// The lower-triangular factor `L`.
    pub fn factor(&self) -> MatRef<'_, f64> {
        self.l.as_ref()
    }

    /// Dimension of the factored matrix.
    pub fn dim(&self) -> usize {
        self.l.nrows()
    }

    /// `log |K|`.
    pub fn log_det(&self) -> f64 {
        self.log_det
    }

    /// `log |K_00|` of the leading `m × m` block (its factor is the leading block of `L`).
    ///
    /// # Panics
    /// If `m > dim`.
    pub fn log_det_leading(&self, m: usize) -> f64 {
        assert!(m <= self.dim());
        2.0 * (0..m).map(|i| self.l[(i, i)].ln()).sum::<f64>()
    }

    /// Replaces `b` by `L⁻¹ b` (each column).
    pub fn solve_lower_in_place(&self, b: faer::MatMut<'_, f64>) {
        solve_lower_triangular_in_place(self.l.as_ref(), b, Par::Seq);
    }

    /// `K⁻¹ b` for a matrix of right-hand sides.
    ///
    /// # Panics
    /// If `b` has the wrong number of rows.
    pub fn solve(&self, b: MatRef<'_, f64>) -> Mat<f64> {
        let mut x = b.to_owned();
        solve_lower_triangular_in_place(self.l.as_ref(), x.as_mut(), Par::Seq);
        solve_upper_triangular_in_place(self.l.transpose(), x.as_mut(), Par::Seq);
        x
    }

    /// `K⁻¹`, symmetric to the last bit.
    pub fn inverse(&self) -> Mat<f64> {
        let n = self.dim();
        let mut x = Mat::<f64>::identity(n, n);
        solve_lower_triangular_in_place(self.l.as_ref(), x.as_mut(), Par::Seq);
        // K⁻¹ = L⁻ᵀ L⁻¹ = Xᵀ X with X = L⁻¹.
        let mut inv = x.transpose() * &x;
        symmetrize(&mut inv);
        inv
    }

    /// `log N(y; 0, K)`.
    ///
    /// # Errors
    /// [`KernelError::ShapeMismatch`] if `y.len() != dim`, [`KernelError::NonFinite`] for NaN/inf.
    pub fn log_density(&self, y: &[f64]) -> Result<f64, KernelError> {
        let ys = MatRef::from_column_major_slice(y, y.len(), 1);
        Ok(self.log_density_many(ys)?[0])
    }

    /// `log N(y_k; 0, K)` for every column `y_k` of `ys` (`dim × m`), with one triangular solve.
    ///
    /// # Errors
    /// As [`Cholesky::log_density`].
    pub fn log_density_many(&self, ys: MatRef<'_, f64>) -> Result<Vec<f64>, KernelError> {
        let n = self.dim();
        if ys.nrows() != n {
            return Err(KernelError::ShapeMismatch {
                name: "vector",
                expected: n,
                found: ys.nrows(),
            });
        }
        for j in 0..ys.ncols() {
            for i in 0..n {
                let v = ys[(i, j)];
                if !v.is_finite() {
                    return Err(KernelError::NonFinite {
                        name: "vector",
                        index: j * n + i,
                        value: v,
                    });
                }
            }
        }
        let mut z = ys.to_owned();
        self.solve_lower_in_place(z.as_mut());
        let c = -0.5 * (self.log_det + n as f64 * LN_2PI);
        Ok((0..z.ncols())
            .map(|j| {
                let q: f64 = (0..n).map(|i| z[(i, j)] * z[(i, j)]).sum();
                c - 0.5 * q
            })
            .collect())
    }
}

fn check_square(k: MatRef<'_, f64>) -> Result<(), KernelError> {
    if k.nrows() != k.ncols() {
        return Err(KernelError::ShapeMismatch {
            name: "covariance (must be square)",
            expected: k.nrows(),
            found: k.ncols(),
        });
    }
    Ok(())
}

fn symmetrize(m: &mut Mat<f64>) {
    let n = m.nrows();
    for i in 0..n {
        for j in 0..i {
            let v = 0.5 * (m[(i, j)] + m[(j, i)]);
            m[(i, j)] = v;
            m[(j, i)] = v;
        }
    }
}

/// From this dimension on, [`log_density_stats`] forms `W` by two blocked symmetric
/// congruences with the Cholesky factor instead of `K⁻¹` and two products: at 480 rows (the
/// 40-frame window of 12 outputs) about 2× faster than four triangular solves and 3× than the
/// products, at 120 rows (12 outputs × 10 frames) the whole objective with its gradient about
/// 20 % faster. Smaller matrices keep the products: the congruences would gain less there (7–18 %
/// of the objective at 80 rows), and fits that are sensitive to rounding (the README's walking
/// fit and the toy job, 4 outputs × 20 frames) would move to other optima. Fits with 100 rows
/// or more (e.g. 12 outputs × 9 frames, 4 outputs × 25) take the congruences (BENCHMARKS.md,
/// *The M-step's congruences* and *The congruences from 100 rows on*).
const SOLVES_FROM: usize = 100;

/// The Gaussian log-density summed over vectors given only their sufficient statistics.
///
/// # Formula
/// For `n` (possibly fractional, e.g. posterior-weighted) vectors with scatter
/// `Σ = Σ_k r_k r_kᵀ` under `N(0, K)`:
///
/// ```text
/// L = −½ tr(K⁻¹ Σ) − ½ n log|K| − ½ n p log 2π
/// ∂L/∂K = W = ½ (K⁻¹ Σ K⁻¹ − n K⁻¹)        (so dL = tr(W dK) for symmetric dK)
/// ```
///
/// Returns `(L, W)`; `W` is symmetric to the last bit.
///
/// # Errors
/// [`KernelError::ShapeMismatch`] if `scatter` is not `dim × dim`.
pub fn log_density_stats(
    chol: &Cholesky,
    n: f64,
    scatter: MatRef<'_, f64>,
) -> Result<(f64, Mat<f64>), KernelError> {
    let p = chol.dim();
    if scatter.nrows() != p || scatter.ncols() != p {
        return Err(KernelError::ShapeMismatch {
            name: "scatter",
            expected: p,
            found: scatter.nrows(),
        });
    }
    if p < SOLVES_FROM {
        let kinv = chol.inverse();
        let ks = &kinv * scatter; // K⁻¹ Σ
        let tr: f64 = (0..p).map(|i| ks[(i, i)]).sum();
        let value = -0.5 * tr - 0.5 * n * (chol.log_det() + p as f64 * LN_2PI);
        let mut w = &ks * &kinv; // K⁻¹ Σ K⁻¹
        for i in 0..p {
            for j in 0..p {
                w[(i, j)] = 0.5 * (w[(i, j)] - n * kinv[(i, j)]);
            }
        }
        symmetrize(&mut w);
        return Ok((value, w));
    }
    // No explicit inverse: X = L⁻¹ Σ L⁻ᵀ gives tr(K⁻¹Σ) = tr X, and
    // K⁻¹ Σ K⁻¹ − n K⁻¹ = L⁻ᵀ (X − n I) L⁻¹; both congruences by the blocked symmetric
    // algorithm (p³ flops each, half of the two triangular solves each took before).
    let (value, x) = whitened(chol, n, scatter);
    Ok((value, half_back_congruence(chol.l.as_ref(), x)))
}

/// The log-density of [`log_density_stats`] and `X − n I` (lower triangle), `X = L⁻¹ Σ L⁻ᵀ`,
/// for a `scatter` of the factor's size.
fn whitened(chol: &Cholesky, n: f64, scatter: MatRef<'_, f64>) -> (f64, Mat<f64>) {
    let p = chol.dim();
    let mut x = scatter.to_owned();
    congruence_by_inverse(chol.l.as_ref(), x.as_mut());
    let tr: f64 = (0..p).map(|i| x[(i, i)]).sum();
    let value = -0.5 * tr - 0.5 * n * (chol.log_det() + p as f64 * LN_2PI);
    for j in 0..p {
        x[(j, j)] -= n;
    }
    (value, x)
}

/// `½ L⁻ᵀ Y L⁻¹` for a symmetric `Y` given by its lower triangle (overwritten): the second
/// congruence of [`log_density_stats`], symmetric to the last bit.
fn half_back_congruence(l: MatRef<'_, f64>, mut x: Mat<f64>) -> Mat<f64> {
    let p = l.nrows();
    // L⁻ᵀ Y L⁻¹ = J (L'⁻¹ (J Y J) L'⁻ᵀ) J with J the reversal of the indices and L' = J Lᵀ J
    // lower triangular: the same algorithm on reversed views (no copies), whose lower triangle
    // is the upper triangle of `x`.
    for j in 0..p {
        for i in (j + 1)..p {
            x[(j, i)] = x[(i, j)];
        }
    }
    congruence_by_inverse(
        l.reverse_rows_and_cols().transpose(),
        x.as_mut().reverse_rows_and_cols_mut(),
    );
    for j in 0..p {
        x[(j, j)] *= 0.5;
        for i in (j + 1)..p {
            let v = 0.5 * x[(j, i)];
            x[(j, i)] = v;
            x[(i, j)] = v;
        }
    }
    x
}

/// Sufficient statistics of vectors that cover only the leading `rows` entries of a Gaussian
/// vector (e.g. segments shorter than the window, in time-major order): their weight and
/// scatter (`rows × rows`). See [`log_density_stats_nested`].
#[derive(Debug, Clone, PartialEq)]
pub struct BlockStats {
    /// How many leading entries the vectors cover.
    pub rows: usize,
    /// `n`: the (possibly fractional) number of vectors.
    pub weight: f64,
    /// `Σ = Σ_k r_k r_kᵀ`, `rows × rows`.
    pub scatter: Mat<f64>,
}

/// [`log_density_stats`] of vectors under `N(0, K)` plus, for each block, of vectors under
/// the marginal of their leading entries, `N(0, K_mm)` (`m` = [`BlockStats::rows`]).
///
/// # Formula
/// The factor of `K_mm` is the leading block `L_m` of `L`, and its inverse the leading block
/// of `L⁻¹`; so with `X = L⁻¹ Σ L⁻ᵀ` and `X_b = L_m⁻¹ Σ_b L_m⁻ᵀ`,
///
/// ```text
/// L = −½ tr X − ½ n (log|K| + p log 2π) + Σ_b [−½ tr X_b − ½ n_b (log|K_mm| + m log 2π)]
/// W = ∂L/∂K = ½ L⁻ᵀ (X − n I + Σ_b embed(X_b − n_b I)) L⁻¹
/// ```
///
/// (`embed` puts an `m × m` matrix in the leading block of a `p × p` zero matrix): one
/// congruence per block and one back congruence for all of them. Without blocks this is
/// [`log_density_stats`] exactly.
///
/// # Errors
/// [`KernelError::ShapeMismatch`] if `scatter` is not `dim × dim` or a block's scatter not
/// `rows × rows` with `rows ≤ dim`.
pub fn log_density_stats_nested(
    chol: &Cholesky,
    n: f64,
    scatter: MatRef<'_, f64>,
    blocks: &[BlockStats],
) -> Result<(f64, Mat<f64>), KernelError> {
    let p = chol.dim();
    if blocks.is_empty() || scatter.nrows() != p || scatter.ncols() != p {
        // (and its shape error)
        return log_density_stats(chol, n, scatter);
    }
    let l = chol.l.as_ref();
    let (mut value, mut x) = whitened(chol, n, scatter);
    for b in blocks {
        let m = b.rows;
        if m > p || b.scatter.nrows() != m || b.scatter.ncols() != m {
            return Err(KernelError::ShapeMismatch {
                name: "block scatter",
                expected: m.min(p),
                found: if b.scatter.nrows() == m {
                    b.scatter.ncols()
                } else {
                    b.scatter.nrows()
                },
            });
        }
        let mut xb = b.scatter.clone();
        congruence_by_inverse(l.submatrix(0, 0, m, m), xb.as_mut());
        let tr: f64 = (0..m).map(|i| xb[(i, i)]).sum();
        value += -0.5 * tr - 0.5 * b.weight * (chol.log_det_leading(m) + m as f64 * LN_2PI);
        for j in 0..m {
            x[(j, j)] -= b.weight;
            for i in j..m {
                x[(i, j)] += xb[(i, j)];
            }
        }
    }
    Ok((value, half_back_congruence(l, x)))
}

/// Block size of [`congruence_by_inverse`].
const CONGRUENCE_BLOCK: usize = 64;

/// `A ← L⁻¹ A L⁻ᵀ` for a symmetric `A` given by its lower triangle, with `L` lower triangular:
/// the blocked algorithm of LAPACK's `dsygst` (itype 1, lower), `p³` flops against `2p³` for
/// two triangular solves. Only the lower triangle of the result is meaningful; the upper one
/// holds intermediate values.
fn congruence_by_inverse(l: MatRef<'_, f64>, mut a: faer::MatMut<'_, f64>) {
    use faer::linalg::matmul::matmul;
    use faer::linalg::matmul::triangular::{BlockStructure, matmul as tri_matmul};
    use faer::reborrow::{Reborrow, ReborrowMut};
    let p = l.nrows();
    let mut k = 0;
    while k < p {
        let kb = CONGRUENCE_BLOCK.min(p - k);
        let (l11, _, l21, l22) = l.submatrix(k, k, p - k, p - k).split_at(kb, kb);
        let (mut a11, _, mut a21, mut a22) = a
            .rb_mut()
            .submatrix_mut(k, k, p - k, p - k)
            .split_at_mut(kb, kb);
        // A11 ← L11⁻¹ A11 L11⁻ᵀ, on the full (symmetrised) block
        for j in 0..kb {
            for i in 0..j {
                a11[(i, j)] = a11[(j, i)];
            }
        }
        solve_lower_triangular_in_place(l11, a11.rb_mut(), Par::Seq);
        solve_lower_triangular_in_place(l11, a11.rb_mut().transpose_mut(), Par::Seq);
        for j in 0..kb {
            for i in 0..j {
                a11[(i, j)] = a11[(j, i)];
            }
        }
        if kb == p - k {
            break;
        }
        // A21 ← A21 L11⁻ᵀ
        solve_lower_triangular_in_place(l11, a21.rb_mut().transpose_mut(), Par::Seq);
        // A21 ← A21 − ½ L21 A11 (before and after the update of A22)
        let sub_half_l21_a11 = |a21: faer::MatMut<'_, f64>| {
            matmul(a21, faer::Accum::Add, l21, a11.rb(), -0.5, Par::Seq);
        };
        sub_half_l21_a11(a21.rb_mut());
        // A22 ← A22 − A21 L21ᵀ − L21 A21ᵀ (lower triangle)
        tri_matmul(
            a22.rb_mut(),
            BlockStructure::TriangularLower,
            faer::Accum::Add,
            a21.rb(),
            BlockStructure::Rectangular,
            l21.transpose(),
            BlockStructure::Rectangular,
            -1.0,
            Par::Seq,
        );
        tri_matmul(
            a22.rb_mut(),
            BlockStructure::TriangularLower,
            faer::Accum::Add,
            l21,
            BlockStructure::Rectangular,
            a21.rb().transpose(),
            BlockStructure::Rectangular,
            -1.0,
            Par::Seq,
        );
        sub_half_l21_a11(a21.rb_mut());
        // A21 ← L22⁻¹ A21
        solve_lower_triangular_in_place(l22, a21.rb_mut(), Par::Seq);
        k += kb;
    }
}

/// `(free indices, conditional mean, conditional covariance)`, as returned by [`condition`].
pub type Conditional = (Vec<usize>, Vec<f64>, Mat<f64>);

/// The Gaussian conditional of the entries not in `observed` given the entries in `observed`
/// take `values`, under `N(0, K)`.
///
/// Returns `(free, mean, cov)`: the indices of the free entries in increasing order, their
/// conditional mean and covariance `K_ff − K_fo K_oo⁻¹ K_of`.
///
/// # Errors
/// [`KernelError::BadIndex`] for a repeated or out-of-range index, [`KernelError::ShapeMismatch`]
/// when `values` and `observed` differ in length, and the errors of [`Cholesky::new`] for
/// `K_oo`.
pub fn condition(
    k: MatRef<'_, f64>,
    observed: &[usize],
    values: &[f64],
) -> Result<Conditional, KernelError> {
    check_square(k)?;
    let n = k.nrows();
    if values.len() != observed.len() {
        return Err(KernelError::ShapeMismatch {
            name: "values",
            expected: observed.len(),
            found: values.len(),
        });
    }
    let mut seen = vec![false; n];
    for &i in observed {
        if i >= n || seen[i] {
            return Err(KernelError::BadIndex {
                name: "observed",
                index: i,
                size: n,
            });
        }
        seen[i] = true;
    }
    let free: Vec<usize> = (0..n).filter(|&i| !seen[i]).collect();
    let koo = Mat::<f64>::from_fn(observed.len(), observed.len(), |a, b| {
        k[(observed[a], observed[b])]
    });
    let kfo = Mat::<f64>::from_fn(free.len(), observed.len(), |a, b| k[(free[a], observed[b])]);
    let kff = Mat::<f64>::from_fn(free.len(), free.len(), |a, b| k[(free[a], free[b])]);
    let (mean, cov) = gaussian_predict(koo.as_ref(), kfo.as_ref(), kff.as_ref(), values)?;
    Ok((free, mean, cov))
}

/// GP prediction: the mean `K_*o K_oo⁻¹ y` and covariance `K_** − K_*o K_oo⁻¹ K_o*` of new
/// entries given observations `y` with covariance `k_oo` (noise included by the caller),
/// cross-covariance `k_so` (`new × observed`) and prior covariance `k_ss` of the new entries.
///
/// # Errors
/// Shape mismatches and the errors of [`Cholesky::new`] for `k_oo`.
pub fn gaussian_predict(
    k_oo: MatRef<'_, f64>,
    k_so: MatRef<'_, f64>,
    k_ss: MatRef<'_, f64>,
    y: &[f64],
) -> Result<(Vec<f64>, Mat<f64>), KernelError> {
    let m = k_oo.nrows();
    if y.len() != m {
        return Err(KernelError::ShapeMismatch {
            name: "observations",
            expected: m,
            found: y.len(),
        });
    }
    if k_so.ncols() != m {
        return Err(KernelError::ShapeMismatch {
            name: "cross-covariance",
            expected: m,
            found: k_so.ncols(),
        });
    }
    if k_ss.nrows() != k_so.nrows() || k_ss.ncols() != k_so.nrows() {
        return Err(KernelError::ShapeMismatch {
            name: "prior covariance of new points",
            expected: k_so.nrows(),
            found: k_ss.nrows(),
        });
    }
    let ns = k_so.nrows();
    if m == 0 {
        return Ok((vec![0.0; ns], k_ss.to_owned()));
    }
    let chol = Cholesky::new(k_oo)?;
    let alpha = chol.solve(MatRef::from_column_major_slice(y, m, 1));
    let mean: Vec<f64> = (0..ns)
        .map(|i| (0..m).map(|j| k_so[(i, j)] * alpha[(j, 0)]).sum())
        .collect();
    // V = L⁻¹ K_o*, cov = K_** − Vᵀ V
    let mut v = k_so.transpose().to_owned();
    chol.solve_lower_in_place(v.as_mut());
    let mut cov = k_ss.to_owned() - v.transpose() * &v;
    symmetrize(&mut cov);
    Ok((mean, cov))
}

/// Predictive mean and covariance of the noise-free LFM outputs at new points, given noisy
/// observations `y` at `(obs_t[i], obs_outputs[i])` (any subset of outputs and times).
///
/// Returns `(mean, cov)` for the new points `(new_t[j], new_outputs[j])`.
///
/// # Errors
/// Invalid times, outputs or shapes, and a non-positive-definite observation covariance.
#[allow(clippy::too_many_arguments)]
pub fn predict_lfm(
    params: &LfmParams,
    noise: &NoiseVar,
    obs_t: &[f64],
    obs_outputs: &[usize],
    y: &[f64],
    new_t: &[f64],
    new_outputs: &[usize],
) -> Result<(Vec<f64>, Mat<f64>), KernelError> {
    let d = params.n_outputs();
    let lo = Layout::symmetric(d, obs_t, obs_outputs)?;
    let mut koo = KernelEval::new(params, &lo, false)?.matrix();
    add_noise(&mut koo, noise, &lo);
    let lso = Layout::new(d, new_t, new_outputs, obs_t, obs_outputs)?;
    let kso = KernelEval::new(params, &lso, false)?.matrix();
    let lss = Layout::symmetric(d, new_t, new_outputs)?;
    let kss = KernelEval::new(params, &lss, false)?.matrix();
    gaussian_predict(koo.as_ref(), kso.as_ref(), kss.as_ref(), y)
}

/// Draws `m` samples from `N(0, K)` as the columns of a `dim × m` matrix: `L z`, `z ~ N(0, I)`.
pub fn sample<R: Rng + ?Sized>(chol: &Cholesky, m: usize, rng: &mut R) -> Mat<f64> {
    let n = chol.dim();
    let z = Mat::<f64>::from_fn(n, m, |_, _| rng.sample(StandardNormal));
    chol.factor() * z
}

/// The sufficient-statistics objective of one LFM state and its gradient with respect to every
/// parameter, as the M-step needs it.
///
/// # Formula
/// With `K = K_yy(θ)` on `layout` (symmetric, `p × p`), `n = Σ γ` and `Σ = Σ γ r rᵀ`:
///
/// ```text
/// L(θ) = −½ tr(K⁻¹ Σ) − ½ n log|K| − ½ n p log 2π
///        + [½ n log|K_00| + ½ n m log 2π]                 (when leading = m > 0)
/// ∂L/∂θ = tr(W ∂K/∂θ),  W = ½(K⁻¹ Σ K⁻¹ − n K⁻¹) + [½ n K_00⁻¹ on the leading block]
/// ```
///
/// The bracketed terms turn the joint density into the conditional density of the remaining
/// entries given the first `m` (the first sample of a segment, whose residual is zero); the
/// factor of `K_00` is the leading block of the factor of `K`, so one factorisation serves both.
///
/// Returns `(L, grad)` with `grad` in the order of [`LfmParams::to_vec`] followed by the `D`
/// noise variances. `jitter` is added to the diagonal (use the same value for a whole fit).
///
/// # Errors
/// Shape mismatches, and [`KernelError::NotPositiveDefinite`] if `K + jitter·I` is not
/// positive definite.
pub fn stats_objective(
    params: &LfmParams,
    noise: &NoiseVar,
    layout: &Layout,
    n: f64,
    scatter: MatRef<'_, f64>,
    leading: usize,
    jitter: f64,
) -> Result<(f64, Vec<f64>), KernelError> {
    stats_objective_nested(params, noise, layout, n, scatter, &[], leading, jitter)
}

/// [`stats_objective`] with statistics of vectors that cover only leading blocks of the
/// layout as well ([`log_density_stats_nested`]): the M-step of variable-length segments,
/// whose shorter segments are the leading blocks of the longest. The `leading` correction
/// applies to every vector, `n + Σ n_b` in all. Without blocks this is [`stats_objective`]
/// exactly.
///
/// # Errors
/// As [`stats_objective`], and a block's shape ([`log_density_stats_nested`]).
#[allow(clippy::too_many_arguments)]
pub fn stats_objective_nested(
    params: &LfmParams,
    noise: &NoiseVar,
    layout: &Layout,
    n: f64,
    scatter: MatRef<'_, f64>,
    blocks: &[BlockStats],
    leading: usize,
    jitter: f64,
) -> Result<(f64, Vec<f64>), KernelError> {
    let ev = KernelEval::new(params, layout, true)?;
    let mut k = ev.matrix();
    if !layout.is_symmetric() || noise.len() != params.n_outputs() {
        return Err(KernelError::ShapeMismatch {
            name: "noise_var or layout",
            expected: params.n_outputs(),
            found: noise.len(),
        });
    }
    add_noise(&mut k, noise, layout);
    let chol = Cholesky::with_fixed_jitter(k.as_ref(), jitter)?;
    let (mut value, mut w) = log_density_stats_nested(&chol, n, scatter, blocks)?;
    if leading > 0 {
        // every vector, of the full layout or of a block, is conditioned on its first entries
        let n = blocks.iter().fold(n, |acc, b| acc + b.weight);
        let m = leading.min(chol.dim());
        value += 0.5 * n * (chol.log_det_leading(m) + m as f64 * LN_2PI);
        let l00 = chol.factor().submatrix(0, 0, m, m).to_owned();
        let c00 = Cholesky {
            log_det: 0.0,
            jitter,
            l: l00,
        };
        let inv00 = c00.inverse();
        for i in 0..m {
            for j in 0..m {
                w[(i, j)] += 0.5 * n * inv00[(i, j)];
            }
        }
    }
    let mut grad = ev.contract(w.as_ref());
    grad.extend(crate::kernel::noise_contract(w.as_ref(), layout));
    Ok((value, grad))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize) -> Mat<f64> {
        Mat::from_fn(n, n, |i, j| {
            let (a, b) = (i as f64, j as f64);
            (-(a - b) * (a - b) / 8.0).exp() + if i == j { 0.1 } else { 0.0 }
        })
    }

    #[test]
    fn log_density_matches_the_formula_in_one_dimension() {
        let k = Mat::from_fn(1, 1, |_, _| 4.0);
        let c = Cholesky::new(k.as_ref()).unwrap();
        let got = c.log_density(&[1.0]).unwrap();
        let want = -0.5 * (2.0 * std::f64::consts::PI * 4.0).ln() - 0.5 * 0.25;
        assert!((got - want).abs() < 1e-15);
    }

    #[test]
    fn stats_log_density_equals_the_sum_of_log_densities() {
        let n = 6;
        let k = spd(n);
        let c = Cholesky::new(k.as_ref()).unwrap();
        let ys = Mat::from_fn(n, 3, |i, j| ((i * 7 + j * 3) % 5) as f64 * 0.3 - 0.5);
        let direct: f64 = c.log_density_many(ys.as_ref()).unwrap().iter().sum();
        let scatter = &ys * ys.transpose();
        let (stats, _) = log_density_stats(&c, 3.0, scatter.as_ref()).unwrap();
        assert!((direct - stats).abs() < 1e-12 * direct.abs());
    }

    /// The nested statistics add the full vectors' log-densities and each block's under its
    /// leading marginal (computed directly), and `W` is their derivative in `K` (central
    /// differences along a symmetric direction): small sizes and sizes past the congruence's
    /// block of 64 rows and [`SOLVES_FROM`], blocks straddling multiples of 64. A block of
    /// weight and scatter zero changes nothing, to the bit.
    #[test]
    fn nested_stats_add_the_leading_marginals() {
        let data = |rows: usize, cols: usize, seed: usize| {
            Mat::from_fn(rows, cols, |i, j| {
                (((i + seed) * 5 + j * 3) % 11) as f64 * 0.15 - 0.7
            })
        };
        for (p, sizes) in [(9, vec![3, 6]), (300, vec![40, 100, 190])] {
            let k = spd(p);
            let full = data(p, 3, 0);
            let ys: Vec<(usize, Mat<f64>)> = sizes
                .iter()
                .enumerate()
                .map(|(i, &m)| (m, data(m, 2 + 2 * i, i + 1)))
                .collect();
            let blocks: Vec<BlockStats> = ys
                .iter()
                .map(|(m, y)| BlockStats {
                    rows: *m,
                    weight: y.ncols() as f64,
                    scatter: y * y.transpose(),
                })
                .collect();
            let direct = |k: &Mat<f64>| -> f64 {
                let c = Cholesky::new(k.as_ref()).unwrap();
                let mut v: f64 = c.log_density_many(full.as_ref()).unwrap().iter().sum();
                for (m, y) in &ys {
                    let km = k.submatrix(0, 0, *m, *m).to_owned();
                    let cm = Cholesky::new(km.as_ref()).unwrap();
                    v += cm.log_density_many(y.as_ref()).unwrap().iter().sum::<f64>();
                }
                v
            };
            let scatter = &full * full.transpose();
            let c = Cholesky::new(k.as_ref()).unwrap();
            let (value, w) = log_density_stats_nested(&c, 3.0, scatter.as_ref(), &blocks).unwrap();
            assert!(
                (value - direct(&k)).abs() < 1e-11 * value.abs(),
                "{p}: {value} {}",
                direct(&k)
            );
            // a direction of Frobenius norm 1, so that the step is small at every size
            let e = Mat::from_fn(p, p, |i, j| (((i + j) * 7 % 5) as f64 - 2.0) * 0.1);
            let norm = e.norm_l2();
            let e = Mat::from_fn(p, p, |i, j| e[(i, j)] / norm);
            let h = 1e-5;
            let at = |s: f64| direct(&Mat::from_fn(p, p, |i, j| k[(i, j)] + s * h * e[(i, j)]));
            let fd = (at(1.0) - at(-1.0)) / (2.0 * h);
            let mut tr = 0.0;
            for i in 0..p {
                for j in 0..p {
                    assert_eq!(w[(i, j)], w[(j, i)]);
                    tr += w[(i, j)] * e[(i, j)];
                }
            }
            assert!(
                (fd - tr).abs() < 1e-6 * tr.abs().max(1.0),
                "{p}: {fd} vs {tr}"
            );
            // the nested path with an empty block is the plain one
            let zero = BlockStats {
                rows: sizes[0],
                weight: 0.0,
                scatter: Mat::zeros(sizes[0], sizes[0]),
            };
            let (a, wa) = log_density_stats(&c, 3.0, scatter.as_ref()).unwrap();
            let (b, wb) = log_density_stats_nested(&c, 3.0, scatter.as_ref(), &[zero]).unwrap();
            if p >= SOLVES_FROM {
                assert_eq!(a.to_bits(), b.to_bits());
                assert!(wa == wb);
            } else {
                // (below SOLVES_FROM the plain statistics take the inverse and products)
                assert!((a - b).abs() < 1e-12 * a.abs());
            }
            // a block larger than the matrix is an error
            let big = BlockStats {
                rows: p + 1,
                weight: 1.0,
                scatter: Mat::zeros(p + 1, p + 1),
            };
            assert!(log_density_stats_nested(&c, 3.0, scatter.as_ref(), &[big]).is_err());
        }
    }

    /// From [`SOLVES_FROM`] rows on, the blocked congruences give the value and `W` of the
    /// inverse-and-products form.
    #[test]
    fn stats_by_solves_match_the_inverse_form() {
        // at the threshold (a whole number of blocks), one row above it (a one-row last
        // block) and a partial last block
        for n in [SOLVES_FROM, SOLVES_FROM + 1, SOLVES_FROM + 17] {
            let k = spd(n);
            let c = Cholesky::new(k.as_ref()).unwrap();
            let ys = Mat::from_fn(n, 7, |i, j| ((i * 5 + j * 3) % 11) as f64 * 0.1 - 0.5);
            let scatter = &ys * ys.transpose();
            let (value, w) = log_density_stats(&c, 7.0, scatter.as_ref()).unwrap();
            let kinv = c.inverse();
            let ks = &kinv * &scatter;
            let tr: f64 = (0..n).map(|i| ks[(i, i)]).sum();
            let want = -0.5 * tr - 0.5 * 7.0 * (c.log_det() + n as f64 * LN_2PI);
            assert!(
                (value - want).abs() < 1e-10 * want.abs(),
                "n {n}: {value} against {want}"
            );
            let kk = &ks * &kinv;
            let scale = (0..n).map(|i| kinv[(i, i)].abs()).fold(0.0, f64::max) * 7.0;
            for i in 0..n {
                for j in 0..n {
                    let want = 0.5 * (kk[(i, j)] - 7.0 * kinv[(i, j)]);
                    assert!((w[(i, j)] - want).abs() < 1e-9 * scale, "n {n} ({i}, {j})");
                    assert_eq!(w[(i, j)], w[(j, i)]);
                }
            }
        }
    }

    #[test]
    fn blocked_congruence_matches_two_solves() {
        for n in [
            1,
            5,
            CONGRUENCE_BLOCK - 1,
            CONGRUENCE_BLOCK,
            CONGRUENCE_BLOCK + 1,
            2 * CONGRUENCE_BLOCK + 37,
        ] {
            let c = Cholesky::new(spd(n).as_ref()).unwrap();
            let ys = Mat::from_fn(n, 9, |i, j| ((i * 7 + j * 3) % 13) as f64 * 0.1 - 0.6);
            let a = &ys * ys.transpose() + Mat::<f64>::identity(n, n);
            let mut want = a.clone();
            solve_lower_triangular_in_place(c.factor(), want.as_mut(), Par::Seq);
            let mut want = want.transpose().to_owned();
            solve_lower_triangular_in_place(c.factor(), want.as_mut(), Par::Seq);
            // only the lower triangle of the input is read
            let mut got = Mat::from_fn(n, n, |i, j| if j <= i { a[(i, j)] } else { f64::NAN });
            congruence_by_inverse(c.factor(), got.as_mut());
            let scale = (0..n).map(|i| want[(i, i)].abs()).fold(0.0, f64::max);
            for j in 0..n {
                for i in j..n {
                    assert!(
                        (got[(i, j)] - want[(i, j)]).abs() < 1e-12 * scale,
                        "n {n} ({i}, {j}): {} against {}",
                        got[(i, j)],
                        want[(i, j)]
                    );
                }
            }
        }
    }

    #[test]
    fn stats_gradient_matches_central_differences() {
        let n = 5;
        let k = spd(n);
        let ys = Mat::from_fn(n, 4, |i, j| ((i * 5 + j * 2) % 7) as f64 * 0.2 - 0.6);
        let scatter = &ys * ys.transpose();
        let c = Cholesky::new(k.as_ref()).unwrap();
        let (_, w) = log_density_stats(&c, 4.0, scatter.as_ref()).unwrap();
        let h = 1e-6;
        for (i, j) in [(0, 0), (1, 3), (4, 2)] {
            let mut kp = k.clone();
            let mut km = k.clone();
            kp[(i, j)] += h;
            km[(i, j)] -= h;
            if i != j {
                kp[(j, i)] += h;
                km[(j, i)] -= h;
            }
            let f = |m: &Mat<f64>| {
                log_density_stats(&Cholesky::new(m.as_ref()).unwrap(), 4.0, scatter.as_ref())
                    .unwrap()
                    .0
            };
            let fd = (f(&kp) - f(&km)) / (2.0 * h);
            let an = if i == j {
                w[(i, j)]
            } else {
                w[(i, j)] + w[(j, i)]
            };
            assert!(
                (fd - an).abs() < 1e-6 * an.abs().max(1.0),
                "({i},{j}) fd {fd} an {an}"
            );
        }
    }

    #[test]
    fn jitter_is_reported_and_bounded() {
        // rank-one matrix: singular, needs jitter
        let k = Mat::from_fn(3, 3, |_, _| 1.0);
        assert!(matches!(
            Cholesky::new(k.as_ref()),
            Err(KernelError::NotPositiveDefinite { .. })
        ));
        let c = Cholesky::with_jitter(k.as_ref(), 1e-6).unwrap();
        assert!(c.jitter() > 0.0 && c.jitter() <= 1e-6);
        let neg = Mat::from_fn(2, 2, |i, j| if i == j { -1.0 } else { 0.0 });
        assert!(matches!(
            Cholesky::with_jitter(neg.as_ref(), 1e-6),
            Err(KernelError::NotPositiveDefinite { .. })
        ));
    }

    #[test]
    fn conditioning_matches_the_two_by_two_formula() {
        let k = Mat::from_fn(2, 2, |i, j| if i == j { 2.0 } else { 0.5 });
        let (free, mean, cov) = condition(k.as_ref(), &[1], &[1.0]).unwrap();
        assert_eq!(free, vec![0]);
        assert!((mean[0] - 0.25).abs() < 1e-15);
        assert!((cov[(0, 0)] - (2.0 - 0.125)).abs() < 1e-15);
        assert!(condition(k.as_ref(), &[1, 1], &[1.0, 1.0]).is_err());
        assert!(condition(k.as_ref(), &[2], &[1.0]).is_err());
    }

    #[test]
    fn samples_have_the_right_covariance() {
        use rand::SeedableRng;
        let n = 3;
        let k = spd(n);
        let c = Cholesky::new(k.as_ref()).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let m = 40_000;
        let s = sample(&c, m, &mut rng);
        let emp = &s * s.transpose() * (1.0 / m as f64);
        for i in 0..n {
            for j in 0..n {
                // standard error of a covariance estimate ≈ sqrt((K_ii K_jj + K_ij²)/m)
                let se = ((k[(i, i)] * k[(j, j)] + k[(i, j)] * k[(i, j)]) / m as f64).sqrt();
                assert!((emp[(i, j)] - k[(i, j)]).abs() < 5.0 * se, "({i},{j})");
            }
        }
    }
}
