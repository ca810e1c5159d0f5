//! `sin` and `cos` of one angle together, for the forward kinematics' hot loop.
//!
//! The platform's `sin_cos` calls `sin` and `cos` separately, each with a general argument
//! reduction; seven of them are most of a forward-kinematics call. Joint angles are small (a few
//! pi at most), so a two-part Cody–Waite reduction by pi/2 is exact enough. On the reduced range
//! |r| <= pi/4 the sine is a degree-13 odd polynomial (a Chebyshev fit, error under 1e-17:
//! `scripts/trig_coefficients.py`), and the cosine is `sqrt(1 - sin^2)`, well conditioned there
//! because the cosine is at least 0.7. Large or non-finite arguments fall back to the standard
//! library.

use std::f64::consts::FRAC_2_PI;

/// pi/2 split so that `k * HALF_PI_HIGH` is exact for |k| < 2^20: the high part keeps 33
/// significant bits, the low part is the rest (pi/2 - high - low is 3.5e-27).
const HALF_PI_HIGH: f64 = 1.5707963267341256;
const HALF_PI_LOW: f64 = 6.077100506506192e-11;
/// Adding and subtracting 1.5 * 2^52 rounds to the nearest integer in plain arithmetic
/// (`f64::round` is a library call on baseline x86-64).
const ROUNDING_SHIFT: f64 = 6755399441055744.0;
/// Beyond this the reduction above loses exactness; the standard library takes over.
const FAST_RANGE: f64 = 1.0e5;

/// `P(u)` with `sin(r) = r + r^3 P(r^2)`, highest power first.
const SINE: [f64; 6] = [
    1.5918129294866608e-10,
    -2.5051131845003624e-08,
    2.755731610255244e-06,
    -0.00019841269836758574,
    0.008333333333330948,
    -0.16666666666666666,
];

/// `(sin x, cos x)`, within about an ulp of the correctly rounded values.
#[inline]
pub fn sin_cos(x: f64) -> (f64, f64) {
    // Written so that NaN also takes the fallback.
    if x.abs() >= FAST_RANGE || x.is_nan() {
        return x.sin_cos();
    }
    let k = (x * FRAC_2_PI + ROUNDING_SHIFT) - ROUNDING_SHIFT;
    let r = (x - k * HALF_PI_HIGH) - k * HALF_PI_LOW;
    // Estrin's scheme: the pairs are independent, so the dependency chain stays short.
    let u = r * r;
    let u2 = u * u;
    let p = (SINE[5] + SINE[4] * u) + u2 * ((SINE[3] + SINE[2] * u) + u2 * (SINE[1] + SINE[0] * u));
    let sin_r = r + r * u * p;
    let cos_r = (1.0 - sin_r * sin_r).sqrt();
    // The quadrant k mod 4 swaps and signs the pair.
    let quadrant = (k as i64) & 3;
    let (first, second) = if quadrant & 1 == 0 {
        (sin_r, cos_r)
    } else {
        (cos_r, sin_r)
    };
    let sin_sign = if quadrant & 2 == 0 { 1.0 } else { -1.0 };
    let cos_sign = if (quadrant + 1) & 2 == 0 { 1.0 } else { -1.0 };
    (sin_sign * first, cos_sign * second)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn leading_coefficients_are_close_to_the_taylor_series() {
        assert!((SINE[5] + 1.0 / 6.0).abs() < 1e-16);
        assert!((SINE[4] - 1.0 / 120.0).abs() < 1e-14);
    }

    #[test]
    fn exact_at_the_quadrant_points_and_falls_back_outside_the_range() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        let (s, c) = sin_cos(std::f64::consts::FRAC_PI_2);
        assert!((s - 1.0).abs() < 1e-16 && c.abs() < 1e-16);
        assert_eq!(sin_cos(1e9), 1e9f64.sin_cos());
        let (s, c) = sin_cos(f64::NAN);
        assert!(s.is_nan() && c.is_nan());
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 200_000,
            rng_seed: proptest::test_runner::RngSeed::Fixed(7),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]
        #[test]
        fn agrees_with_the_standard_library(x in -20.0..20.0f64) {
            let (s, c) = sin_cos(x);
            prop_assert!((s - x.sin()).abs() <= 2.5e-16, "sin {x}: {s} against {}", x.sin());
            prop_assert!((c - x.cos()).abs() <= 2.5e-16, "cos {x}: {c} against {}", x.cos());
        }
    }
}
