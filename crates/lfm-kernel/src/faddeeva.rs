//! Thin wrapper over the `errorfunctions` crate's Faddeeva function.
//!
//! Everything in the kernel is written with the scaled complementary error function
//! `erfcx(z) = exp(z²) erfc(z) = w(iz)`, which is bounded (`|erfcx(z)| ≤ 1`) for `Re z ≥ 0`.

use num_complex::Complex64;

/// `erfcx(z) = exp(z²)·erfc(z) = w(iz)` for complex `z`, to machine precision.
#[inline]
pub fn erfcx(z: Complex64) -> Complex64 {
    errorfunctions::erfcx_with_relerror(z, 0.0)
}

/// The Faddeeva function `w(z) = exp(−z²)·erfc(−iz)`.
#[inline]
pub fn w(z: Complex64) -> Complex64 {
    errorfunctions::w_with_relerror(z, 0.0)
}

/// `exp(p)·erfc(z)` without overflow, given `x = exp(p − z²)` formed analytically by the caller
/// and `e = exp(p)` evaluated only when needed (`Re z < 0`).
///
/// For `Re z ≥ 0` this is `x·erfcx(z)`; otherwise the reflection
/// `erfc(z) = 2 − erfc(−z)` gives `2·exp(p) − x·erfcx(−z)`.
#[inline]
pub fn exp_erfc(x: Complex64, z: Complex64, exp_p: impl FnOnce() -> Complex64) -> Complex64 {
    if z.re >= 0.0 {
        x * erfcx(z)
    } else {
        2.0 * exp_p() - x * erfcx(-z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfcx_matches_known_values() {
        // erfcx(0) = 1; erfcx(1) = e·erfc(1) = 0.42758357615580700442
        assert!((erfcx(Complex64::new(0.0, 0.0)) - 1.0).norm() < 1e-15);
        let v = erfcx(Complex64::new(1.0, 0.0));
        assert!((v.re - 0.427_583_576_155_807).abs() < 1e-15 && v.im.abs() < 1e-15);
        // w(1+i) = 0.30474420525691259245 + 0.20821893820283162728 i (Abramowitz & Stegun 7.1)
        let w11 = w(Complex64::new(1.0, 1.0));
        assert!(
            (w11 - Complex64::new(0.304_744_205_256_912_6, 0.208_218_938_202_831_63)).norm()
                < 1e-15
        );
    }

    #[test]
    fn reflection_agrees_with_direct_formula_where_both_are_finite() {
        let z = Complex64::new(-0.7, 0.4);
        let p = Complex64::new(0.3, -0.2);
        let x = (p - z * z).exp();
        let got = exp_erfc(x, z, || p.exp());
        // exp(p)·erfc(z) = exp(p)·(2 − erfc(−z)), with erfc(−z) = exp(−z²)·erfcx(−z)
        let want = p.exp() * (2.0 - (-(z * z)).exp() * erfcx(-z));
        assert!((got - want).norm() < 1e-15);
    }
}
