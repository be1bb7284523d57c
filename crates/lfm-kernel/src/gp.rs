//! Gaussian-process utilities (work in progress).
use crate::LfmError;
use faer::{Mat, MatRef};

/// A Cholesky factorisation.
#[derive(Debug, Clone)]
pub struct Cholesky {
    l: Mat<f64>,
}
impl Cholesky {
    /// Factorise.
    ///
    /// # Errors
    /// not positive definite.
    pub fn new(k: MatRef<'_, f64>) -> Result<Self, LfmError> {
        let _ = k;
        Ok(Self { l: Mat::zeros(0, 0) })
    }
    /// Log density.
    ///
    /// # Errors
    /// shape.
    pub fn log_density(&self, y: &[f64]) -> Result<f64, LfmError> {
        let _ = (y, &self.l);
        Ok(0.0)
    }
}
