//! Segments with missing values (`docs/model.md`, *Missing values*).
//!
//! A segment's residual `r` (`S·D`, time-major) is its values minus its first frame `y_0`,
//! zero at the first sample by definition. What the data give of it are the rows of
//! `z = A r + B c`:
//!
//! - `r[d] = 0` for every output `d` (the first sample; always, as for a complete segment);
//! - for each observed value after the first of an output whose first value is observed,
//!   `r[i·D + d] = y_i[d] − y_0[d]`;
//! - for an output whose first value is missing, its values are measured from `y_p[d]`, the
//!   output's last observed value before the segment (`a` frames before its first frame):
//!   `y_i[d] − y_p[d] = r[i·D + d] + c_d` with `c_d = y_0[d] − y_p[d] ~ N(0, v_d)`, the
//!   step over those `a` frames, independent of the segment's residual, `v_d = s₁ a²` with
//!   `s₁` the output's mean square of `y_t − y_{t−1}` over its observed neighbours;
//! - for an output whose first value is missing and that has no observed value before the
//!   segment (the start of a trajectory), only differences are known:
//!   `r[i·D + d] − r[j·D + d] = y_i[d] − y_j[d]`, `j` its first observed sample in the segment.
//!
//! Under `r ~ N(0, K)` this is `z ~ N(0, M)` with `M = A K Aᵀ + B V Bᵀ`, exactly; the first `D`
//! rows are the first sample, so the factor of `M` starts with the factor of `K_00` and
//! condition mode divides by `N(0; 0, K_00)` as for a complete segment. EM's complete data is
//! `r`: `E[r rᵀ | z] = K (u uᵀ − G) K + K` with `u = Aᵀ M⁻¹ z` and `G = Aᵀ M⁻¹ A`.

use faer::{Mat, MatRef};

use crate::gp::Cholesky;
use crate::lfm_error::LfmError;
use crate::trajectory::Trajectory;

/// What the data give of one segment's residual.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SegmentObs {
    /// Per row of `A`: the residual entry (`i·D + d`) and, for a difference, the entry it is
    /// taken from.
    pub rows: Vec<(usize, Option<usize>)>,
    /// `z`, one value per row.
    pub values: Vec<f64>,
    /// Per output, the value its rows are measured from: its first value, its last observed
    /// value before the segment, the first observed one in the segment (differences), or
    /// `NaN` (missing, and no value of the output in the segment).
    pub level: Vec<f64>,
    /// Per output, the variance `v_d` of the step from its last value before the segment to
    /// its missing first value (0 otherwise).
    pub level_var: Vec<f64>,
    /// Per output measured by differences, the residual entry of its first observed sample.
    pub reference: Vec<Option<usize>>,
}

/// Per output of `t`, `s₁`: the mean square of `y_t − y_{t−1}` over observed neighbours
/// (falling back on the variance of its values, and at least `1e-12` times its mean square).
pub(crate) fn step_variances(t: &Trajectory) -> Vec<f64> {
    (0..t.n_outputs())
        .map(|o| {
            let v: Vec<f64> = (0..t.n_frames()).map(|g| t.frame(g)[o]).collect();
            let mean_sq = |it: &mut dyn Iterator<Item = f64>| -> Option<f64> {
                let (mut n, mut s) = (0usize, 0.0);
                for x in it {
                    if !x.is_nan() {
                        n += 1;
                        s += x * x;
                    }
                }
                (n > 0).then(|| s / n as f64)
            };
            let obs: Vec<f64> = v.iter().copied().filter(|x| !x.is_nan()).collect();
            let mean = obs.iter().sum::<f64>() / obs.len().max(1) as f64;
            let var =
                obs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / obs.len().max(1) as f64;
            let scale = mean_sq(&mut v.iter().copied()).unwrap_or(0.0);
            let floor = 1e-12 * scale.max(f64::MIN_POSITIVE);
            mean_sq(&mut v.windows(2).map(|w| w[1] - w[0]))
                .unwrap_or(var)
                .max(floor)
        })
        .collect()
}

impl SegmentObs {
    /// The observation of segment `n` of `t` (segment length `s`), with `steps` the
    /// trajectory's [`step_variances`].
    pub fn of_segment(t: &Trajectory, n: usize, s: usize, steps: &[f64]) -> Self {
        Self::of_window(t, Trajectory::segment_start(n, s), s, steps)
    }

    /// [`SegmentObs::of_segment`] of the `s` frames from frame `f0` (a segment of a
    /// variable-length segmentation).
    pub fn of_window(t: &Trajectory, f0: usize, s: usize, steps: &[f64]) -> Self {
        let d = t.n_outputs();
        let y0 = t.frame(f0);
        let mut rows: Vec<(usize, Option<usize>)> = (0..d).map(|o| (o, None)).collect();
        let mut values = vec![0.0; d];
        let mut level: Vec<f64> = y0.to_vec();
        let mut level_var = vec![0.0; d];
        let mut reference: Vec<Option<usize>> = vec![None; d];
        // outputs measured by differences: their first observed sample in the segment
        let mut pending = vec![false; d];
        for o in 0..d {
            if !y0[o].is_nan() {
                continue;
            }
            if let Some(p) = (0..f0).rev().find(|&g| !t.frame(g)[o].is_nan()) {
                let a = (f0 - p) as f64;
                level[o] = t.frame(p)[o];
                level_var[o] = steps[o] * a * a;
            } else {
                pending[o] = true;
            }
        }
        for i in 1..s {
            let y = t.frame(f0 + i);
            for o in 0..d {
                if y[o].is_nan() {
                    continue;
                }
                if pending[o] {
                    pending[o] = false;
                    level[o] = y[o];
                    reference[o] = Some(i * d + o);
                } else if level[o].is_nan() {
                    // unreachable: a missing first value has a level or is pending
                } else {
                    rows.push((i * d + o, reference[o]));
                    values.push(y[o] - level[o]);
                }
            }
        }
        Self {
            rows,
            values,
            level,
            level_var,
            reference,
        }
    }

    /// Number of rows of `A`.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// `M = A K Aᵀ + B V Bᵀ`.
    pub fn project(&self, k: MatRef<'_, f64>) -> Mat<f64> {
        let d = self.level_var.len();
        let at = |i: usize, b: &(usize, Option<usize>)| -> f64 {
            k[(i, b.0)] - b.1.map_or(0.0, |r| k[(i, r)])
        };
        let m = self.rows.len();
        Mat::from_fn(m, m, |a, b| {
            let (ra, rb) = (&self.rows[a], &self.rows[b]);
            let (i, j) = (ra.0, rb.0);
            let shared = if i >= d && j >= d && i % d == j % d {
                self.level_var[i % d]
            } else {
                0.0
            };
            at(ra.0, rb) - ra.1.map_or(0.0, |r| at(r, rb)) + shared
        })
    }

    /// Adds `w Aᵀ x` to `out` (a vector over the residual's entries).
    pub fn add_transposed(&self, w: f64, x: &[f64], out: &mut [f64]) {
        for (&(i, r), &v) in self.rows.iter().zip(x) {
            out[i] += w * v;
            if let Some(r) = r {
                out[r] -= w * v;
            }
        }
    }

    /// Adds `w Aᵀ X A` to `out` (`X` is `len × len`, `out` `n × n`).
    pub fn add_sandwich(&self, w: f64, x: MatRef<'_, f64>, out: &mut Mat<f64>) {
        let m = self.rows.len();
        for a in 0..m {
            let (ia, ra) = self.rows[a];
            for b in 0..m {
                let (ib, rb) = self.rows[b];
                let v = w * x[(a, b)];
                if v == 0.0 {
                    continue;
                }
                out[(ia, ib)] += v;
                if let Some(rb) = rb {
                    out[(ia, rb)] -= v;
                }
                if let Some(ra) = ra {
                    out[(ra, ib)] -= v;
                    if let Some(rb) = rb {
                        out[(ra, rb)] += v;
                    }
                }
            }
        }
    }
}

/// A window's observation with its factor, for the segments of every length that start with
/// it (variable-length segments): the rows of a segment of `f` frames are the rows of frames
/// `< f`, a prefix of the window's (rows come in frame order and each depends only on earlier
/// frames), so its `M` is a leading block of the window's and its factor the leading block of
/// the window's factor.
pub(crate) struct Prefixes<'a> {
    obs: &'a SegmentObs,
    chol: Cholesky,
    /// `L⁻¹ z`.
    white: Vec<f64>,
    /// Rows of the segments of `f + 1` frames, for `f` below the window's length.
    rows_upto: Vec<usize>,
}

impl<'a> Prefixes<'a> {
    /// Factorises the window's `M` under `K` (`n_outputs` outputs, `frames` frames).
    pub fn new(
        obs: &'a SegmentObs,
        k: MatRef<'_, f64>,
        n_outputs: usize,
        frames: usize,
    ) -> Result<Self, LfmError> {
        let chol = Cholesky::new(obs.project(k).as_ref())?;
        let mut w = Mat::<f64>::from_fn(obs.len(), 1, |a, _| obs.values[a]);
        chol.solve_lower_in_place(w.as_mut());
        let white = w.col_as_slice(0).to_vec();
        let rows_upto = (0..frames)
            .map(|f| {
                obs.rows
                    .iter()
                    .take_while(|(i, _)| i / n_outputs <= f)
                    .count()
            })
            .collect();
        Ok(Self {
            obs,
            chol,
            white,
            rows_upto,
        })
    }

    /// `log N(z_f; 0, M_f)` of the segment of `f` frames (`1 ≤ f ≤` the window's length).
    pub fn log_density(&self, f: usize) -> f64 {
        let m = self.rows_upto[f - 1];
        let l = self.chol.factor();
        let (mut q, mut logdet) = (0.0, 0.0);
        for a in 0..m {
            q += self.white[a] * self.white[a];
            logdet += l[(a, a)].ln();
        }
        -0.5 * q - logdet - 0.5 * m as f64 * crate::gp::LN_2PI
    }

    /// Number of rows (values, the first sample's included) of the segment of `f` frames.
    pub fn n_rows(&self, f: usize) -> usize {
        self.rows_upto[f - 1]
    }
}

/// One state's view of one segment with missing values: the factor of `M = A K Aᵀ`.
pub(crate) struct Projected {
    pub chol: Cholesky,
}

impl Projected {
    /// Factorises `A K Aᵀ`.
    pub fn new(obs: &SegmentObs, k: MatRef<'_, f64>) -> Result<Self, LfmError> {
        Ok(Self {
            chol: Cholesky::new(obs.project(k).as_ref())?,
        })
    }

    /// `log N(z; 0, M)`.
    pub fn log_density(&self, obs: &SegmentObs) -> Result<f64, LfmError> {
        Ok(self.chol.log_density(&obs.values)?)
    }
}

/// Accumulates `Σ w (u uᵀ − G)` and `Σ w` over a state's segments with missing values, turned
/// into the expected scatter `K (Σ w (u uᵀ − G)) K + (Σ w) K` by [`Expected::scatter`].
pub(crate) struct Expected {
    inner: Mat<f64>,
    weight: f64,
}

impl Expected {
    pub fn new(n: usize) -> Self {
        Self {
            inner: Mat::zeros(n, n),
            weight: 0.0,
        }
    }

    /// Total weight added.
    pub fn weight(&self) -> f64 {
        self.weight
    }

    /// Adds segment `obs` with weight `w` (its factor under the state, `p`).
    pub fn add(&mut self, obs: &SegmentObs, p: &Projected, w: f64) {
        if w == 0.0 {
            return;
        }
        let m = obs.len();
        let zs = MatRef::from_column_major_slice(&obs.values, m, 1);
        let mz = p.chol.solve(zs);
        let mut u = vec![0.0; self.inner.nrows()];
        obs.add_transposed(1.0, mz.col_as_slice(0), &mut u);
        for (i, &ui) in u.iter().enumerate() {
            if ui == 0.0 {
                continue;
            }
            for (j, &uj) in u.iter().enumerate() {
                self.inner[(i, j)] += w * ui * uj;
            }
        }
        let minv = p.chol.inverse();
        obs.add_sandwich(-w, minv.as_ref(), &mut self.inner);
        self.weight += w;
    }

    /// Adds the segments of `f` frames that start with the window of `p`, with weights
    /// `weights` (`(f, w)` pairs): `u_f = X_fᵀ (L⁻¹ z)_f` and `G_f = X_fᵀ X_f` with `X = L⁻¹ A`
    /// and `_f` the first `n_rows(f)` rows, so `Σ w_f G_f = Σ_a τ_a x_a x_aᵀ` with `τ_a` the
    /// weight of the segments that hold row `a`.
    pub fn add_prefixes(&mut self, p: &Prefixes<'_>, weights: &[(usize, f64)]) {
        let total: f64 = weights.iter().map(|x| x.1).sum();
        if total == 0.0 {
            return;
        }
        let n = self.inner.nrows();
        let m = weights.iter().map(|&(f, _)| p.n_rows(f)).max().unwrap_or(0);
        // X = L⁻¹ A over the rows any segment uses (the factor's leading block)
        let mut x = Mat::<f64>::zeros(m, n);
        for (a, &(i, r)) in p.obs.rows.iter().take(m).enumerate() {
            x[(a, i)] += 1.0;
            if let Some(r) = r {
                x[(a, r)] -= 1.0;
            }
        }
        let l = p.chol.factor().submatrix(0, 0, m, m);
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            l,
            x.as_mut(),
            faer::Par::Seq,
        );
        // τ_a, and u_f by cumulative sums over the rows
        let mut tau = vec![0.0; m];
        for &(f, w) in weights {
            for t in tau.iter_mut().take(p.n_rows(f)) {
                *t += w;
            }
        }
        let mut sorted: Vec<(usize, f64)> = weights.to_vec();
        sorted.sort_by_key(|x| x.0);
        // rows √w_f u_f of U and √τ_a x_a of Y: Σ w u uᵀ − Σ τ x xᵀ = UᵀU − YᵀY
        let mut uu = Mat::<f64>::zeros(sorted.len(), n);
        let mut u = vec![0.0; n];
        let mut done = 0;
        for (row, &(f, w)) in sorted.iter().enumerate() {
            for a in done..p.n_rows(f) {
                let za = p.white[a];
                for (i, ui) in u.iter_mut().enumerate() {
                    *ui += x[(a, i)] * za;
                }
            }
            done = done.max(p.n_rows(f));
            let sw = w.sqrt();
            for (i, &ui) in u.iter().enumerate() {
                uu[(row, i)] = sw * ui;
            }
        }
        let y = Mat::<f64>::from_fn(m, n, |a, i| tau[a].sqrt() * x[(a, i)]);
        self.inner += uu.transpose() * &uu - y.transpose() * &y;
        self.weight += total;
    }

    /// `Σ w E[r rᵀ | z] = K (Σ w (u uᵀ − G)) K + (Σ w) K`, symmetric.
    pub fn scatter(&self, k: MatRef<'_, f64>) -> Mat<f64> {
        let mut s = k * (&self.inner * k);
        let n = s.nrows();
        for i in 0..n {
            for j in 0..n {
                s[(i, j)] += self.weight * k[(i, j)];
            }
        }
        for i in 0..n {
            for j in 0..i {
                let v = 0.5 * (s[(i, j)] + s[(j, i)]);
                s[(i, j)] = v;
                s[(j, i)] = v;
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::condition;

    fn spd(n: usize) -> Mat<f64> {
        Mat::from_fn(n, n, |i, j| {
            let (a, b) = (i as f64, j as f64);
            (-(a - b) * (a - b) / 8.0).exp() + if i == j { 0.3 } else { 0.0 }
        })
    }

    fn obs_of(t: &Trajectory, n: usize, s: usize) -> SegmentObs {
        SegmentObs::of_segment(t, n, s, &step_variances(t))
    }

    /// 2 outputs, 4 frames (one segment of 4): output 0 loses its first value and frame 2,
    /// output 1 frame 3.
    fn holed() -> Trajectory {
        let nan = f64::NAN;
        Trajectory::new(2, vec![nan, 0.5, 0.3, -0.2, nan, 0.4, 1.1, nan]).unwrap()
    }

    /// `x = (r, c)` with `c ~ N(0, v)` independent of `r ~ N(0, K)`, and the matrix `B` with
    /// `z = B x` written out from the rows (an independent construction of `A` and `B`).
    fn joint(obs: &SegmentObs, k: &Mat<f64>, d: usize) -> (Mat<f64>, Mat<f64>) {
        let n = k.nrows();
        let lv = obs.level_var.clone();
        let cx = Mat::from_fn(n + d, n + d, |i, j| match (i >= n, j >= n) {
            (false, false) => k[(i, j)],
            (true, true) if i == j => lv[i - n],
            _ => 0.0,
        });
        let b = Mat::from_fn(obs.len(), n + d, |a, j| {
            let (i, r) = obs.rows[a];
            if j < n {
                f64::from(u8::from(j == i)) - f64::from(u8::from(Some(j) == r))
            } else if i >= d && i % d == j - n && lv[j - n] > 0.0 {
                1.0
            } else {
                0.0
            }
        });
        (cx, b)
    }

    /// The segments of every length that start with one window, from the window's factor,
    /// are the segments one by one: densities and expected scatter.
    #[test]
    fn prefixes_of_a_window_are_its_shorter_segments() {
        let nan = f64::NAN;
        // 2 outputs, 9 frames; output 0 misses the window's first frame (a level from frame
        // 1), output 1 a middle frame; frame 0 is before the window
        let v = vec![
            0.1, 0.2, 0.3, 0.1, nan, 0.0, 0.5, 0.4, 0.2, nan, 0.7, 0.9, 0.3, 0.2, nan, nan, 1.0,
            0.5,
        ];
        let t = Trajectory::new(2, v).unwrap();
        let steps = step_variances(&t);
        let (b, frames) = (2, 7);
        let k = spd(2 * frames);
        let obs = SegmentObs::of_window(&t, b, frames, &steps);
        let p = Prefixes::new(&obs, k.as_ref(), 2, frames).unwrap();
        let weights = [(3, 0.2), (5, 0.5), (6, 0.1), (7, 0.7)];
        let mut fast = Expected::new(2 * frames);
        fast.add_prefixes(&p, &weights);
        let mut slow = Expected::new(2 * frames);
        for &(f, w) in &weights {
            let of = SegmentObs::of_window(&t, b, f, &steps);
            let pf = Projected::new(&of, k.as_ref()).unwrap();
            let want = pf.log_density(&of).unwrap();
            assert!((p.log_density(f) - want).abs() < 1e-12, "{f}");
            assert_eq!(p.n_rows(f), of.len());
            slow.add(&of, &pf, w);
        }
        let (a, e) = (fast.scatter(k.as_ref()), slow.scatter(k.as_ref()));
        for i in 0..a.nrows() {
            for j in 0..a.ncols() {
                assert!((a[(i, j)] - e[(i, j)]).abs() < 1e-11, "({i}, {j})");
            }
        }
    }

    #[test]
    fn rows_are_the_first_sample_then_values_or_differences() {
        let obs = obs_of(&holed(), 0, 4);
        // r[0], r[1] = 0; output 1: frames 1, 2 against frame 0; output 0, with no value
        // before the segment: frame 3 − frame 1
        assert_eq!(
            obs.rows,
            vec![(0, None), (1, None), (3, None), (5, None), (6, Some(2))]
        );
        let want = [0.0, 0.0, -0.2 - 0.5, 0.4 - 0.5, 1.1 - 0.3];
        for (g, w) in obs.values.iter().zip(want) {
            assert!((g - w).abs() < 1e-15);
        }
        assert_eq!(obs.reference, vec![Some(2), None]);
        assert_eq!(obs.level_var, vec![0.0, 0.0]);
    }

    #[test]
    fn a_missing_first_value_is_measured_from_the_last_value_before_it() {
        let nan = f64::NAN;
        // one output, segments of 3 frames: frames 0..2 and 2..4; frame 2 missing
        let t = Trajectory::new(1, vec![0.0, 1.0, nan, 4.0, 6.0]).unwrap();
        let obs = obs_of(&t, 1, 3);
        assert_eq!(obs.rows, vec![(0, None), (1, None), (2, None)]);
        assert_eq!(obs.values, vec![0.0, 4.0 - 1.0, 6.0 - 1.0]);
        // one frame back; steps observed: 1 and 2, so s₁ = (1 + 4) / 2
        assert!((obs.level_var[0] - 2.5).abs() < 1e-15);
        assert_eq!(obs.level, vec![1.0]);
        // the previous segment simply misses its last value
        let prev = obs_of(&t, 0, 3);
        assert_eq!(prev.rows, vec![(0, None), (1, None)]);
    }

    #[test]
    fn a_complete_segment_gives_the_plain_density() {
        let t = Trajectory::new(2, vec![0.1, 0.5, 0.3, -0.2, 0.7, 0.4, 1.1, 0.9]).unwrap();
        let obs = obs_of(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let r = t.residuals(4);
        let direct = Cholesky::new(k.as_ref())
            .unwrap()
            .log_density(r.col_as_slice(0))
            .unwrap();
        assert!((p.log_density(&obs).unwrap() - direct).abs() < 1e-12);
    }

    /// A segment with both kinds (a level from before the segment and differences), its
    /// density and expected scatter against the joint Gaussian of `(r, c)` written out.
    #[test]
    fn density_and_expected_scatter_are_those_of_the_joint_gaussian() {
        let nan = f64::NAN;
        // 2 outputs, segments of 4: frames 0..3 and 3..6; in segment 1 output 0 misses its
        // first value (level from frame 2), output 1 frame 5
        let t = Trajectory::new(
            2,
            vec![
                0.1, 0.2, 0.3, 0.1, 0.2, 0.4, nan, 0.6, 0.9, 0.5, 1.1, nan, 1.0, 0.8,
            ],
        )
        .unwrap();
        let obs = obs_of(&t, 1, 4);
        assert!(obs.level_var[0] > 0.0);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let (cx, b) = joint(&obs, &k, 2);
        let cz = &b * &cx * b.transpose();
        let want = Cholesky::new(cz.as_ref())
            .unwrap()
            .log_density(&obs.values)
            .unwrap();
        assert!((p.log_density(&obs).unwrap() - want).abs() < 1e-12);
        let mut e = Expected::new(8);
        e.add(&obs, &p, 1.5);
        let got = e.scatter(k.as_ref());
        let cxz = &cx * b.transpose();
        let gain = Cholesky::new(cz.as_ref()).unwrap().solve(cxz.transpose());
        let zm = MatRef::from_column_major_slice(&obs.values, obs.len(), 1);
        let mean = gain.transpose() * zm;
        let cov = &cx - &cxz * &gain;
        for i in 0..8 {
            for j in 0..8 {
                let w = 1.5 * (mean[(i, 0)] * mean[(j, 0)] + cov[(i, j)]);
                assert!(
                    (got[(i, j)] - w).abs() < 1e-12,
                    "({i},{j}) {} vs {w}",
                    got[(i, j)]
                );
            }
        }
    }

    /// Differences are the flat-prior limit of the observed values: with the unknown level
    /// `c ~ N(0, τ²)`, `log p(y_obs) + ½ log(2π τ²) → log p(z)` as `τ → ∞`, and the second
    /// moment given `y_obs` tends to the one given `z`.
    #[test]
    fn differences_are_the_flat_prior_limit_of_the_observed_values() {
        let t = holed();
        let obs = obs_of(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let got = p.log_density(&obs).unwrap();
        let tau2 = 1e6_f64;
        let cx = Mat::from_fn(9, 9, |i, j| match (i, j) {
            (8, 8) => tau2,
            (8, _) | (_, 8) => 0.0,
            _ => k[(i, j)],
        });
        // observed: r[0] = r[1] = 0, r[3], r[5], and y[1][0] = c + r[2], y[3][0] = c + r[6]
        let picks: [&[usize]; 6] = [&[0], &[1], &[3], &[5], &[2, 8], &[6, 8]];
        let b = Mat::from_fn(6, 9, |a, j| if picks[a].contains(&j) { 1.0 } else { 0.0 });
        let y = [0.0, 0.0, -0.2 - 0.5, 0.4 - 0.5, 0.3, 1.1];
        let cyy = &b * &cx * b.transpose();
        let full = Cholesky::new(cyy.as_ref())
            .unwrap()
            .log_density(&y)
            .unwrap();
        let limit = full + 0.5 * (2.0 * std::f64::consts::PI * tau2).ln();
        assert!((got - limit).abs() < 1e-5, "{got} vs {limit}");
        let mut e = Expected::new(8);
        e.add(&obs, &p, 1.0);
        let s = e.scatter(k.as_ref());
        let cxy = &cx * b.transpose();
        let gain = Cholesky::new(cyy.as_ref()).unwrap().solve(cxy.transpose());
        let ym = MatRef::from_column_major_slice(&y, 6, 1);
        let mean = gain.transpose() * ym;
        let cov = &cx - &cxy * &gain;
        for i in 0..8 {
            for j in 0..8 {
                let w = mean[(i, 0)] * mean[(j, 0)] + cov[(i, j)];
                assert!(
                    (s[(i, j)] - w).abs() < 1e-6,
                    "({i},{j}) {} vs {w}",
                    s[(i, j)]
                );
            }
        }
    }

    /// `E[r rᵀ | z]` against the conditional of the entries given the observed ones from
    /// [`condition`] (a segment whose first values are observed, so `z` picks entries of `r`).
    #[test]
    fn expected_scatter_is_the_conditional_second_moment() {
        let nan = f64::NAN;
        let t = Trajectory::new(2, vec![0.2, 0.5, 0.3, nan, nan, 0.4, 1.1, 0.8]).unwrap();
        let obs = obs_of(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let mut e = Expected::new(8);
        e.add(&obs, &p, 2.0);
        let got = e.scatter(k.as_ref());
        let observed: Vec<usize> = obs.rows.iter().map(|r| r.0).collect();
        let (free, mean, cov) = condition(k.as_ref(), &observed, &obs.values).unwrap();
        let mut m = [0.0; 8];
        for (&i, &v) in observed.iter().zip(&obs.values) {
            m[i] = v;
        }
        for (a, &i) in free.iter().enumerate() {
            m[i] = mean[a];
        }
        for i in 0..8 {
            for j in 0..8 {
                let c = match (
                    free.iter().position(|&f| f == i),
                    free.iter().position(|&f| f == j),
                ) {
                    (Some(a), Some(b)) => cov[(a, b)],
                    _ => 0.0,
                };
                let want = 2.0 * (m[i] * m[j] + c);
                assert!(
                    (got[(i, j)] - want).abs() < 1e-12,
                    "({i},{j}) {} vs {want}",
                    got[(i, j)]
                );
            }
        }
    }

    /// The same formula for a complete segment gives exactly `r rᵀ`.
    #[test]
    fn expected_scatter_of_a_complete_segment_is_its_scatter() {
        let t = Trajectory::new(2, vec![0.1, 0.5, 0.3, -0.2, 0.7, 0.4, 1.1, 0.9]).unwrap();
        let obs = obs_of(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let mut e = Expected::new(8);
        e.add(&obs, &p, 1.0);
        let got = e.scatter(k.as_ref());
        let r = t.residuals(4);
        for i in 0..8 {
            for j in 0..8 {
                let want = r[(i, 0)] * r[(j, 0)];
                assert!((got[(i, j)] - want).abs() < 1e-10, "({i},{j})");
            }
        }
    }
}
