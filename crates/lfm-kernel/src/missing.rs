//! Segments with missing values (`docs/model.md`, *Missing values*).
//!
//! A segment's residual `r` (`S·D`, time-major) is its values minus its first frame `y_0`,
//! zero at the first sample by definition. What the data give of it are the rows of
//! `z = A r + B c`:
//!
//! - `r[d] = 0` for every output `d` (the first sample; always, as for a complete segment);
//! - for each observed value after the first of an output whose first value is observed,
//!   `r[i·D + d] = y_i[d] − y_0[d]`;
//! - for an output whose first value is missing, its level is unknown: `y_0[d] = m_d + c_d`
//!   with `m_d` the value interpolated from the output's nearest observed values around that
//!   frame and `c_d ~ N(0, v_d)` the error of that interpolation (a property of the data,
//!   the same for every state), so each observed `y_i[d] − m_d = r[i·D + d] + c_d`.
//!
//! Under `r ~ N(0, K)` this is `z ~ N(0, M)` with `M = A K Aᵀ + B V Bᵀ`, exactly; the first
//! `D` rows are the first sample, so the factor of `M` starts with the factor of `K_00` and
//! condition mode divides by `N(0; 0, K_00)` as for a complete segment. EM's complete data is
//! `r`: `E[r rᵀ | z] = K (u uᵀ − G) K + K` with `u = Aᵀ M⁻¹ z` and `G = Aᵀ M⁻¹ A`.

use faer::{Mat, MatRef};

use crate::gp::Cholesky;
use crate::lfm_error::LfmError;
use crate::trajectory::Trajectory;

/// What the data give of one segment's residual.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SegmentObs {
    /// The residual entry (`i·D + d`) of each row of `A`.
    pub rows: Vec<usize>,
    /// `z`, one value per row.
    pub values: Vec<f64>,
    /// Per output, the level its values are measured from: its first value, or where that
    /// is missing the value interpolated there, or `NaN` (missing, and no value of the
    /// output in the segment).
    pub level: Vec<f64>,
    /// Per output, the variance `v_d` of its interpolated first value (0 where observed).
    pub level_var: Vec<f64>,
}

/// The interpolated value of output `o` at frame `f` of `t` and the variance of its error:
/// between the nearest observed values `a` frames before and `b` after, linear, with
/// variance `s₂ (a b)²`; from one side only, the nearest value, with variance `s₁ n²` for a
/// distance of `n` frames. `s₂` is the mean square of `y_t − (y_{t−1} + y_{t+1})/2` and `s₁`
/// of `y_t − y_{t−1}` over the output's observed neighbours (falling back on its variance).
/// `None` for an output never observed.
fn interpolate(t: &Trajectory, f: usize, o: usize) -> Option<(f64, f64)> {
    let y = |g: usize| t.frame(g)[o];
    let before = (0..f).rev().find(|&g| !y(g).is_nan());
    let after = (f + 1..t.n_frames()).find(|&g| !y(g).is_nan());
    let (s1, s2) = roughness(t, o);
    match (before, after) {
        (Some(p), Some(q)) => {
            let (a, b) = ((f - p) as f64, (q - f) as f64);
            let m = (b * y(p) + a * y(q)) / (a + b);
            Some((m, s2 * (a * b) * (a * b)))
        }
        (Some(p), None) => Some((y(p), s1 * ((f - p) as f64).powi(2))),
        (None, Some(q)) => Some((y(q), s1 * ((q - f) as f64).powi(2))),
        (None, None) => None,
    }
}

/// `(s₁, s₂)` of [`interpolate`] for output `o`, each at least `1e-12` times the output's
/// mean square.
fn roughness(t: &Trajectory, o: usize) -> (f64, f64) {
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
    let var = obs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / obs.len().max(1) as f64;
    let scale = mean_sq(&mut v.iter().copied()).unwrap_or(0.0);
    let floor = 1e-12 * scale.max(f64::MIN_POSITIVE);
    let s1 = mean_sq(&mut v.windows(2).map(|w| w[1] - w[0])).unwrap_or(var);
    let s2 = mean_sq(&mut v.windows(3).map(|w| w[1] - 0.5 * (w[0] + w[2]))).unwrap_or(s1);
    (s1.max(floor), s2.max(floor))
}

impl SegmentObs {
    /// The observation of segment `n` of `t` (segment length `s`).
    pub fn of_segment(t: &Trajectory, n: usize, s: usize) -> Self {
        let d = t.n_outputs();
        let f0 = Trajectory::segment_start(n, s);
        let y0 = t.frame(f0);
        let mut rows: Vec<usize> = (0..d).collect();
        let mut values = vec![0.0; d];
        let mut level_var = vec![0.0; d];
        // the level an output's values are measured from: its first value, or where that is
        // missing the value interpolated there
        let mut level: Vec<f64> = y0.to_vec();
        for o in 0..d {
            if y0[o].is_nan() {
                let has_values = (1..s).any(|i| !t.frame(f0 + i)[o].is_nan());
                if let (true, Some((m, v))) = (has_values, interpolate(t, f0, o)) {
                    level[o] = m;
                    level_var[o] = v;
                }
                // else the output has no value here and its level stays missing
            }
        }
        for i in 1..s {
            let y = t.frame(f0 + i);
            for o in 0..d {
                if !y[o].is_nan() {
                    rows.push(i * d + o);
                    values.push(y[o] - level[o]);
                }
            }
        }
        Self {
            rows,
            values,
            level,
            level_var,
        }
    }

    /// Number of rows of `A`.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// `M = A K Aᵀ + B V Bᵀ`.
    pub fn project(&self, k: MatRef<'_, f64>) -> Mat<f64> {
        let d = self.level_var.len();
        let m = self.rows.len();
        Mat::from_fn(m, m, |a, b| {
            let (i, j) = (self.rows[a], self.rows[b]);
            let shared = if i >= d && i % d == j % d && j >= d {
                self.level_var[i % d]
            } else {
                0.0
            };
            k[(i, j)] + shared
        })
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

    /// Adds segment `obs` with weight `w` (its factor under the state, `p`).
    pub fn add(&mut self, obs: &SegmentObs, p: &Projected, w: f64) {
        if w == 0.0 {
            return;
        }
        let m = obs.len();
        let zs = MatRef::from_column_major_slice(&obs.values, m, 1);
        let mz = p.chol.solve(zs);
        let mut u = vec![0.0; self.inner.nrows()];
        for (&i, &v) in obs.rows.iter().zip(mz.col_as_slice(0)) {
            u[i] += v;
        }
        for (i, &ui) in u.iter().enumerate() {
            if ui == 0.0 {
                continue;
            }
            for (j, &uj) in u.iter().enumerate() {
                self.inner[(i, j)] += w * ui * uj;
            }
        }
        let minv = p.chol.inverse();
        for (a, &i) in obs.rows.iter().enumerate() {
            for (b, &j) in obs.rows.iter().enumerate() {
                self.inner[(i, j)] -= w * minv[(a, b)];
            }
        }
        self.weight += w;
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

    /// 2 outputs, 4 frames (one segment of 4): output 0 loses its first value and frame 2,
    /// output 1 frame 3.
    fn holed() -> Trajectory {
        let nan = f64::NAN;
        Trajectory::new(2, vec![nan, 0.5, 0.3, -0.2, nan, 0.4, 1.1, nan]).unwrap()
    }

    #[test]
    fn rows_are_the_first_sample_then_values_from_the_start_or_its_interpolation() {
        let obs = SegmentObs::of_segment(&holed(), 0, 4);
        assert_eq!(obs.rows, vec![0, 1, 2, 3, 5, 6]);
        // output 0's first value: the nearest observed one (0.3, one frame on), with the
        // variance of one step; its values have no observed neighbour pair, so that is the
        // variance of its values (0.16)
        let want = [0.0, 0.0, 0.0, -0.2 - 0.5, 0.4 - 0.5, 1.1 - 0.3];
        for (g, w) in obs.values.iter().zip(want) {
            assert!((g - w).abs() < 1e-15, "{:?}", obs.values);
        }
        assert!((obs.level_var[0] - 0.16).abs() < 1e-15);
        assert_eq!(obs.level_var[1], 0.0);
    }

    #[test]
    fn interpolation_between_neighbours_grows_with_the_gap() {
        let nan = f64::NAN;
        // y = t² observed except at frames 2, 3, 4
        let v: Vec<f64> = (0..8)
            .map(|t| {
                if (2..5).contains(&t) {
                    nan
                } else {
                    (t * t) as f64
                }
            })
            .collect();
        let t = Trajectory::new(1, v).unwrap();
        let (m, var) = interpolate(&t, 3, 0).unwrap();
        // frames 1 and 5: (1 + 25) / 2; second differences of t² are 2, so s₂ = 1
        assert!((m - 13.0).abs() < 1e-12);
        assert!((var - 1.0 * 4.0 * 4.0).abs() < 1e-12);
        let (m, _) = interpolate(&t, 2, 0).unwrap();
        assert!((m - (3.0 * 1.0 + 25.0) / 4.0).abs() < 1e-12);
        assert!(interpolate(&Trajectory::new(1, vec![nan; 3]).unwrap(), 1, 0).is_none());
    }

    #[test]
    fn a_complete_segment_gives_the_plain_density() {
        let t = Trajectory::new(2, vec![0.1, 0.5, 0.3, -0.2, 0.7, 0.4, 1.1, 0.9]).unwrap();
        let obs = SegmentObs::of_segment(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let r = t.residuals(4);
        let direct = Cholesky::new(k.as_ref())
            .unwrap()
            .log_density(r.col_as_slice(0))
            .unwrap();
        assert!((p.log_density(&obs).unwrap() - direct).abs() < 1e-12);
    }

    /// The joint Gaussian of the residual and the unknown level written out: `x = (r, c)`
    /// with `c ~ N(0, v)`, observed `B x` = `r[0]`, `r[1]`, `r[2] + c`, `r[3]`, `r[5]`,
    /// `r[6] + c` (the segment of [`holed`]).
    fn brute_force(k: &Mat<f64>, v: f64) -> (Mat<f64>, Mat<f64>) {
        let cx = Mat::from_fn(9, 9, |i, j| match (i, j) {
            (8, 8) => v,
            (8, _) | (_, 8) => 0.0,
            _ => k[(i, j)],
        });
        let picks: [&[usize]; 6] = [&[0], &[1], &[2, 8], &[3], &[5], &[6, 8]];
        let b = Mat::from_fn(6, 9, |a, j| if picks[a].contains(&j) { 1.0 } else { 0.0 });
        (cx, b)
    }

    #[test]
    fn the_density_is_that_of_the_values_with_the_level_unknown() {
        let obs = SegmentObs::of_segment(&holed(), 0, 4);
        let k = spd(8);
        let got = Projected::new(&obs, k.as_ref())
            .unwrap()
            .log_density(&obs)
            .unwrap();
        let (cx, b) = brute_force(&k, obs.level_var[0]);
        let cyy = &b * &cx * b.transpose();
        let want = Cholesky::new(cyy.as_ref())
            .unwrap()
            .log_density(&obs.values)
            .unwrap();
        assert!((got - want).abs() < 1e-12, "{got} vs {want}");
    }

    #[test]
    fn expected_scatter_is_the_conditional_second_moment_with_the_level_unknown() {
        let obs = SegmentObs::of_segment(&holed(), 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let mut e = Expected::new(8);
        e.add(&obs, &p, 1.5);
        let got = e.scatter(k.as_ref());
        let (cx, b) = brute_force(&k, obs.level_var[0]);
        let cyy = &b * &cx * b.transpose();
        let cxy = &cx * b.transpose();
        let chol = Cholesky::new(cyy.as_ref()).unwrap();
        let gain = chol.solve(cxy.transpose()); // Cyy⁻¹ Cyx
        let ym = MatRef::from_column_major_slice(&obs.values, 6, 1);
        let mean = gain.transpose() * ym;
        let cov = &cx - &cxy * &gain;
        for i in 0..8 {
            for j in 0..8 {
                let want = 1.5 * (mean[(i, 0)] * mean[(j, 0)] + cov[(i, j)]);
                assert!(
                    (got[(i, j)] - want).abs() < 1e-12,
                    "({i},{j}) {} vs {want}",
                    got[(i, j)]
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
        let obs = SegmentObs::of_segment(&t, 0, 4);
        let k = spd(8);
        let p = Projected::new(&obs, k.as_ref()).unwrap();
        let mut e = Expected::new(8);
        e.add(&obs, &p, 2.0);
        let got = e.scatter(k.as_ref());
        let (free, mean, cov) = condition(k.as_ref(), &obs.rows, &obs.values).unwrap();
        let mut m = [0.0; 8];
        for (&i, &v) in obs.rows.iter().zip(&obs.values) {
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
        let obs = SegmentObs::of_segment(&t, 0, 4);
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
