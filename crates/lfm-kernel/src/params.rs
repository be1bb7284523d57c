//! Validated LFM parameters.

use crate::error::KernelError;

/// Parameters of one second-order latent force model with `D` outputs and `Q` latent forces.
///
/// Output `d` obeys `y_d'' + C_d y_d' + B_d y_d = Σ_q S_{d,q} u_q(t)`, `y_d(0) = y_d'(0) = 0`,
/// with independent unit-variance latent forces of covariance `exp(−(t−t')²/l_q²)`.
///
/// Constructed only through [`LfmParams::new`] / [`LfmParams::from_flat`], which validate
/// every entry, so a value of this type is always usable: springs, dampers and lengthscales
/// are finite and positive, sensitivities finite (any sign).
///
/// # Parameter order
/// Gradients and flat vectors use one order everywhere ([`LfmParams::to_vec`]):
/// `B_0 … B_{D−1}, C_0 … C_{D−1}, S_{0,0} … S_{0,Q−1}, S_{1,0} … S_{D−1,Q−1}, l_0 … l_{Q−1}`,
/// `2D + DQ + Q` numbers in all.
#[derive(Debug, Clone, PartialEq)]
pub struct LfmParams {
    spring: Vec<f64>,
    damper: Vec<f64>,
    sensitivity: Vec<f64>,
    lengthscale: Vec<f64>,
}

fn check_positive(name: &'static str, v: &[f64]) -> Result<(), KernelError> {
    for (index, &value) in v.iter().enumerate() {
        if !value.is_finite() {
            return Err(KernelError::NonFinite { name, index, value });
        }
        if value <= 0.0 {
            return Err(KernelError::NonPositive { name, index, value });
        }
    }
    Ok(())
}

pub(crate) fn check_finite(name: &'static str, v: &[f64]) -> Result<(), KernelError> {
    for (index, &value) in v.iter().enumerate() {
        if !value.is_finite() {
            return Err(KernelError::NonFinite { name, index, value });
        }
    }
    Ok(())
}

impl LfmParams {
    /// Validates and builds the parameters.
    ///
    /// `sensitivity` has one row per output and one column per latent force.
    ///
    /// # Errors
    /// [`KernelError::Empty`] without outputs or forces, [`KernelError::ShapeMismatch`] when the
    /// lengths disagree, [`KernelError::NonFinite`] / [`KernelError::NonPositive`] for bad values.
    ///
    /// # Examples
    /// ```
    /// use lfm_kernel::LfmParams;
    /// let p = LfmParams::new(vec![1.0, 4.0], vec![0.5, 5.0], vec![vec![1.0], vec![-0.3]], vec![1.2])?;
    /// assert_eq!((p.n_outputs(), p.n_forces(), p.n_params()), (2, 1, 7));
    /// assert!(LfmParams::new(vec![-1.0], vec![1.0], vec![vec![1.0]], vec![1.0]).is_err());
    /// # Ok::<(), lfm_kernel::KernelError>(())
    /// ```
    pub fn new(
        spring: Vec<f64>,
        damper: Vec<f64>,
        sensitivity: Vec<Vec<f64>>,
        lengthscale: Vec<f64>,
    ) -> Result<Self, KernelError> {
        let d = spring.len();
        if sensitivity.len() != d {
            return Err(KernelError::ShapeMismatch {
                name: "sensitivity",
                expected: d,
                found: sensitivity.len(),
            });
        }
        let q = lengthscale.len();
        let mut flat = Vec::with_capacity(d * q);
        for row in &sensitivity {
            if row.len() != q {
                return Err(KernelError::ShapeMismatch {
                    name: "sensitivity row",
                    expected: q,
                    found: row.len(),
                });
            }
            flat.extend_from_slice(row);
        }
        Self::from_flat(spring, damper, flat, lengthscale)
    }

    /// Like [`LfmParams::new`] with the sensitivities as one row-major `D×Q` vector.
    ///
    /// # Errors
    /// As [`LfmParams::new`].
    pub fn from_flat(
        spring: Vec<f64>,
        damper: Vec<f64>,
        sensitivity: Vec<f64>,
        lengthscale: Vec<f64>,
    ) -> Result<Self, KernelError> {
        let d = spring.len();
        let q = lengthscale.len();
        if d == 0 {
            return Err(KernelError::Empty { name: "spring" });
        }
        if q == 0 {
            return Err(KernelError::Empty {
                name: "lengthscale",
            });
        }
        if damper.len() != d {
            return Err(KernelError::ShapeMismatch {
                name: "damper",
                expected: d,
                found: damper.len(),
            });
        }
        if sensitivity.len() != d * q {
            return Err(KernelError::ShapeMismatch {
                name: "sensitivity",
                expected: d * q,
                found: sensitivity.len(),
            });
        }
        check_positive("spring", &spring)?;
        check_positive("damper", &damper)?;
        check_finite("sensitivity", &sensitivity)?;
        check_positive("lengthscale", &lengthscale)?;
        Ok(Self {
            spring,
            damper,
            sensitivity,
            lengthscale,
        })
    }

    /// Rebuilds parameters of `d` outputs and `q` forces from a flat vector in the documented
    /// order (the inverse of [`LfmParams::to_vec`]).
    ///
    /// # Errors
    /// [`KernelError::ShapeMismatch`] if `v.len() != 2d + dq + q`, plus the checks of
    /// [`LfmParams::new`].
    pub fn from_vec(d: usize, q: usize, v: &[f64]) -> Result<Self, KernelError> {
        let n = 2 * d + d * q + q;
        if v.len() != n {
            return Err(KernelError::ShapeMismatch {
                name: "parameter vector",
                expected: n,
                found: v.len(),
            });
        }
        Self::from_flat(
            v[..d].to_vec(),
            v[d..2 * d].to_vec(),
            v[2 * d..2 * d + d * q].to_vec(),
            v[2 * d + d * q..].to_vec(),
        )
    }

    /// The parameters as one flat vector (see the type's documentation for the order).
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.n_params());
        v.extend_from_slice(&self.spring);
        v.extend_from_slice(&self.damper);
        v.extend_from_slice(&self.sensitivity);
        v.extend_from_slice(&self.lengthscale);
        v
    }

    /// Number of outputs `D`.
    pub fn n_outputs(&self) -> usize {
        self.spring.len()
    }

    /// Number of latent forces `Q`.
    pub fn n_forces(&self) -> usize {
        self.lengthscale.len()
    }

    /// Number of parameters, `2D + DQ + Q`.
    pub fn n_params(&self) -> usize {
        let (d, q) = (self.n_outputs(), self.n_forces());
        2 * d + d * q + q
    }

    /// Springs `B` (length `D`).
    pub fn spring(&self) -> &[f64] {
        &self.spring
    }

    /// Dampers `C` (length `D`).
    pub fn damper(&self) -> &[f64] {
        &self.damper
    }

    /// Sensitivities, row-major `D×Q`.
    pub fn sensitivity_flat(&self) -> &[f64] {
        &self.sensitivity
    }

    /// Sensitivity `S_{d,q}`.
    ///
    /// # Panics
    /// If `d` or `q` is out of range.
    pub fn sensitivity(&self, d: usize, q: usize) -> f64 {
        assert!(
            d < self.n_outputs() && q < self.n_forces(),
            "sensitivity index out of range"
        );
        self.sensitivity[d * self.n_forces() + q]
    }

    /// Lengthscales `l` (length `Q`).
    pub fn lengthscale(&self) -> &[f64] {
        &self.lengthscale
    }

    /// Index of `B_d` in the flat order.
    pub fn index_spring(&self, d: usize) -> usize {
        d
    }

    /// Index of `C_d` in the flat order.
    pub fn index_damper(&self, d: usize) -> usize {
        self.n_outputs() + d
    }

    /// Index of `S_{d,q}` in the flat order.
    pub fn index_sensitivity(&self, d: usize, q: usize) -> usize {
        2 * self.n_outputs() + d * self.n_forces() + q
    }

    /// Index of `l_q` in the flat order.
    pub fn index_lengthscale(&self, q: usize) -> usize {
        2 * self.n_outputs() + self.n_outputs() * self.n_forces() + q
    }

    /// Relative distance from critical damping of output `d`, `(C² − 4B)/(4B)`: negative when
    /// under-damped, positive when over-damped, zero when critically damped.
    pub fn damping_gap(&self, d: usize) -> f64 {
        let (b, c) = (self.spring[d], self.damper[d]);
        c.mul_add(c, -4.0 * b) / (4.0 * b)
    }
}

/// Validated per-output observation noise variances `σ²_d` (all finite and positive).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseVar(Vec<f64>);

impl NoiseVar {
    /// Validates the variances.
    ///
    /// # Errors
    /// [`KernelError::Empty`], [`KernelError::NonFinite`] or [`KernelError::NonPositive`].
    pub fn new(v: Vec<f64>) -> Result<Self, KernelError> {
        if v.is_empty() {
            return Err(KernelError::Empty { name: "noise_var" });
        }
        check_positive("noise_var", &v)?;
        Ok(Self(v))
    }

    /// The variances.
    pub fn as_slice(&self) -> &[f64] {
        &self.0
    }

    /// Number of outputs.
    pub fn len(&self) -> usize {
        self.0.len()
    }

    /// Always false (validated non-empty); provided for API symmetry.
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}
