//! eˣ and erf(x) as branch-free polynomials, so that the passes that call them vectorise.

/// eˣ without a libm call, so the loops that use it vectorise: x = n·ln 2 + r with |r| ≤ ln 2 / 2
/// (Cody–Waite, ln 2 split in two so n·ln 2 is exact), eʳ by its degree-7 Taylor polynomial
/// (relative error below 2⁻²³ there), 2ⁿ built in the exponent bits. Below ln(2⁻¹²⁶) the result is
/// 0 (as f32 `exp` underflows there, bar subnormals) and above ln(f32::MAX) it is +∞.
#[inline(always)]
pub(super) fn exp(x: f32) -> f32 {
    const LOG2_E: f32 = core::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    const LOWEST: f32 = -87.336_54; // ln(2⁻¹²⁶)
    const HIGHEST: f32 = 88.722_84; // ln(f32::MAX)
    // Adding and removing 1.5·2²³ rounds to the nearest integer without a `roundf` call.
    const ROUND: f32 = 12_582_912.0;
    let clamped = x.clamp(LOWEST, HIGHEST);
    let n = (clamped * LOG2_E + ROUND) - ROUND;
    let r = (clamped - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // n ∈ [−126, 128]: 2ⁿ is normal up to 127; n = 128 only where x is at HIGHEST, split in two.
    let half = f32::from_bits((((n as i32) / 2 + 127) as u32) << 23);
    let rest = f32::from_bits((((n as i32) - (n as i32) / 2 + 127) as u32) << 23);
    let y = p * half * rest;
    if x < LOWEST {
        0.0
    } else if x > HIGHEST {
        f32::INFINITY
    } else {
        y
    }
}

/// erf(x) without libm's branching `erff`, so that it vectorises: below |x| = ½ its Taylor series
/// to x¹³ (relative error below 10⁻⁷), above it Abramowitz & Stegun 7.1.26 on [`exp`] (absolute
/// error 1.5·10⁻⁷, about 3·10⁻⁷ in f32, where the series would need too many terms). Both are
/// computed and one selected, which keeps the loop branch-free.
#[inline(always)]
pub(super) fn erf(x: f32) -> f32 {
    let a = x.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_8 + t * (-1.453_152_1 + t * 1.061_405_4))));
    let tail = (1.0 - poly * exp(-a * a)).copysign(x);
    // 2/√π · Σ (−1)ⁿ x²ⁿ⁺¹ / (n! (2n + 1)), n ≤ 6.
    let x2 = x * x;
    let series = core::f32::consts::FRAC_2_SQRT_PI
        * x
        * (1.0
            + x2 * (-1.0 / 3.0
                + x2 * (1.0 / 10.0
                    + x2 * (-1.0 / 42.0
                        + x2 * (1.0 / 216.0 + x2 * (-1.0 / 1320.0 + x2 * (1.0 / 9360.0)))))));
    if a < 0.5 { series } else { tail }
}

#[cfg(test)]
mod tests {
    use super::{erf, exp};

    #[test]
    fn exp_is_within_two_ulp_of_the_exact_value_over_the_f32_range() {
        let mut x = -87.3f32;
        while x < 88.7 {
            let exact = f64::from(x).exp();
            let relative = ((f64::from(exp(x)) - exact) / exact).abs();
            assert!(
                relative < 2.4e-7,
                "exp({x}) = {} vs {exact}: {relative:e}",
                exp(x)
            );
            x += 0.0137;
        }
        assert_eq!(exp(-88.0), 0.0);
        assert_eq!(exp(-3.0e38), 0.0);
        assert_eq!(exp(89.0), f32::INFINITY);
        assert!(exp(f32::NAN).is_nan());
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn erf_is_within_four_tenths_of_a_millionth_of_libm_and_relatively_exact_near_zero() {
        let mut x = -6.0f32;
        while x < 6.0 {
            let (ours, exact) = (f64::from(erf(x)), libm::erf(f64::from(x)));
            assert!((ours - exact).abs() < 4e-7, "erf({x}) = {ours} vs {exact}");
            if x.abs() < 0.5 && x != 0.0 {
                let relative = ((ours - exact) / exact).abs();
                assert!(
                    relative < 3e-7,
                    "erf({x}) = {ours} vs {exact}: {relative:e}"
                );
            }
            x += 0.000_7;
        }
        assert_eq!(erf(0.0), 0.0);
    }
}
