//! SQUAREM extrapolation for accelerated EM (Varadhan & Roland 2008, *Simple and globally
//! convergent methods for accelerating the convergence of any EM algorithm*, scheme S3).
//!
//! From three consecutive EM points `x₀, x₁ = M(x₀), x₂ = M(x₁)` (coordinates in which EM's
//! steps are smooth), with `r = x₁ − x₀`, `v = x₂ − 2x₁ + x₀` and the step
//! `α = −‖r‖/‖v‖` bounded to `[−α_max, −1]`, the extrapolated point is
//! `x₀ − 2αr + α²v`; `α = −1` gives `x₂` itself. A caller keeps the point only if its objective
//! is above `x₂`'s, so EM stays monotone. The bound follows the authors' rule
//! ([`StepBound`]).

/// The bound `α_max` on the step, adapted as in Varadhan & Roland's method: it starts at 1, is
/// multiplied by 4 after a cycle whose step reached it and was kept (a plain EM cycle at bound
/// 1 counts as kept), and divided by 4, down to 1, after one whose step reached it and was
/// rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepBound(f64);

impl StepBound {
    /// The first cycle's bound, 1.
    pub fn new() -> Self {
        Self(1.0)
    }

    /// The current bound `α_max ≥ 1`.
    pub fn get(&self) -> f64 {
        self.0
    }

    /// After a cycle with step `alpha` (`None`: no extrapolation was made), kept or not.
    pub fn update(&mut self, alpha: Option<f64>, kept: bool) {
        let at_bound = match alpha {
            Some(a) => a <= -self.0,
            None => self.0 == 1.0,
        };
        if at_bound {
            self.0 = if kept {
                self.0 * 4.0
            } else {
                (self.0 / 4.0).max(1.0)
            };
        }
    }
}

impl Default for StepBound {
    fn default() -> Self {
        Self::new()
    }
}

/// The extrapolated point and its step `α` over the coordinates not marked in `keep` (those
/// keep their value at `x₂`), or `None` when there is nothing to extrapolate: `α = −1` (the
/// point is `x₂`), no coordinate moved, or a non-finite norm.
///
/// # Panics
/// If the slices differ in length.
pub fn squarem_point(
    x0: &[f64],
    x1: &[f64],
    x2: &[f64],
    keep: &[bool],
    alpha_max: f64,
) -> Option<(Vec<f64>, f64)> {
    let n = x2.len();
    assert!(
        x0.len() == n && x1.len() == n && keep.len() == n,
        "coordinate lengths"
    );
    let (mut rr, mut vv) = (0.0, 0.0);
    for i in (0..n).filter(|&i| !keep[i]) {
        let r = x1[i] - x0[i];
        let v = x2[i] - 2.0 * x1[i] + x0[i];
        rr += r * r;
        vv += v * v;
    }
    if !rr.is_finite() || !vv.is_finite() || vv <= 0.0 {
        return None;
    }
    let alpha = (-(rr / vv).sqrt()).clamp(-alpha_max, -1.0);
    if alpha == -1.0 {
        return None;
    }
    let x = (0..n)
        .map(|i| {
            if keep[i] {
                x2[i]
            } else {
                let r = x1[i] - x0[i];
                let v = x2[i] - 2.0 * x1[i] + x0[i];
                x0[i] - 2.0 * alpha * r + alpha * alpha * v
            }
        })
        .collect();
    Some((x, alpha))
}

/// Whether coordinate `i` is to keep its value: not finite at one of the three points, or
/// the same at all three.
pub fn unmoved(x0: &[f64], x1: &[f64], x2: &[f64]) -> Vec<bool> {
    (0..x2.len())
        .map(|i| {
            !(x0[i].is_finite() && x1[i].is_finite() && x2[i].is_finite())
                || (x1[i] == x0[i] && x2[i] == x1[i])
        })
        .collect()
}

/// A probability vector at extrapolated values `x` (its values at `x₂` are `p2`): an entry
/// that would not stay positive takes a tenth of its value at `x₂` (so a zero stays zero),
/// then the vector is renormalised. `None` if it sums to zero.
pub fn probabilities(x: &[f64], p2: &[f64]) -> Option<Vec<f64>> {
    let e: Vec<f64> = x
        .iter()
        .zip(p2)
        .map(|(&v, &p)| if v > 0.0 { v } else { 0.1 * p })
        .collect();
    let sum: f64 = e.iter().sum();
    (sum > 0.0 && sum.is_finite()).then(|| e.iter().map(|v| v / sum).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On `x_k = x* + c ρᵏ` one step lands on `x*`, with `α = −1/(1 − ρ)`.
    #[test]
    fn one_step_lands_on_the_limit_of_a_linear_sequence() {
        let limit = [1.0, -2.0, 0.5];
        let c = [0.3, 0.1, -0.7];
        let rho = 0.75;
        let at = |k: i32| -> Vec<f64> {
            (0..3)
                .map(|i| limit[i] + c[i] * f64::powi(rho, k))
                .collect()
        };
        let (x0, x1, x2) = (at(0), at(1), at(2));
        let keep = unmoved(&x0, &x1, &x2);
        let (x, alpha) = squarem_point(&x0, &x1, &x2, &keep, 10.0).unwrap();
        assert!((alpha + 4.0).abs() < 1e-12, "{alpha}");
        for i in 0..3 {
            assert!((x[i] - limit[i]).abs() < 1e-12);
        }
        // bounded at 2: x₀ + 4r + 4v
        let (x, alpha) = squarem_point(&x0, &x1, &x2, &keep, 2.0).unwrap();
        assert_eq!(alpha, -2.0);
        let want = x0[1] + 4.0 * (x1[1] - x0[1]) + 4.0 * (x2[1] - 2.0 * x1[1] + x0[1]);
        assert!((x[1] - want).abs() < 1e-12);
        // nothing to do at bound 1, or when nothing moves
        assert!(squarem_point(&x0, &x1, &x2, &keep, 1.0).is_none());
        assert!(squarem_point(&x2, &x2, &x2, &unmoved(&x2, &x2, &x2), 4.0).is_none());
    }

    #[test]
    fn kept_coordinates_and_probabilities_stay_valid() {
        let (x0, x1, x2) = (
            [0.0, 1.0, f64::NEG_INFINITY],
            [0.5, 1.0, 0.0],
            [0.7, 1.0, 1.0],
        );
        assert_eq!(unmoved(&x0, &x1, &x2), vec![false, true, true]);
        let (x, _) = squarem_point(&x0, &x1, &x2, &unmoved(&x0, &x1, &x2), 4.0).unwrap();
        assert_eq!((x[1], x[2]), (1.0, 1.0));
        let p = probabilities(&[0.8, -0.1, 0.3, 0.0], &[0.5, 0.2, 0.3, 0.0]).unwrap();
        let want = [0.8, 0.02, 0.3, 0.0].map(|v| v / 1.12);
        for i in 0..4 {
            assert!((p[i] - want[i]).abs() < 1e-15);
        }
        assert!(probabilities(&[-1.0], &[0.0]).is_none());
    }

    #[test]
    fn the_bound_grows_at_the_bound_and_shrinks_on_rejection() {
        let mut b = StepBound::new();
        b.update(None, true); // plain EM at bound 1
        assert_eq!(b.get(), 4.0);
        b.update(Some(-2.0), true); // inside the bound
        assert_eq!(b.get(), 4.0);
        b.update(Some(-4.0), true);
        assert_eq!(b.get(), 16.0);
        b.update(Some(-16.0), false);
        assert_eq!(b.get(), 4.0);
        b.update(None, true); // no step inside a bound above 1
        assert_eq!(b.get(), 4.0);
        b.update(Some(-4.0), false);
        b.update(Some(-1.0), false);
        assert_eq!(b.get(), 1.0);
    }
}
