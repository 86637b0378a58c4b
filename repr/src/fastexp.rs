//! A branch-free `exp` for `f32` that the compiler vectorises, for the decaying surfaces
//! (a time surface renders one `exp` per pixel per output: 180,000 per millisecond on a
//! DAVIS346 at 1 kHz).
//!
//! Range reduction `x = n ln 2 + r` with `|r| <= ln 2 / 2` (ln 2 split in a high and a low part),
//! a degree-7 Taylor polynomial for `e^r` (truncation error below 1e-8 relative), and `2^n`
//! built from its exponent bits. Maximum error measured in the tests: 2 ulp against `f64::exp`
//! on [-87, 88]. Below -87.3 (where `e^x` leaves the normal `f32` range) the result is 0.

pub(crate) const LOG2_E: f32 = std::f32::consts::LOG2_E;
/// ln 2 in two parts: the high part has trailing zero bits so `n * LN2_HI` is exact.
pub(crate) const LN2_HI: f32 = 0.693_359_4;
pub(crate) const LN2_LO: f32 = -2.121_944_4e-4;
/// Adding and subtracting 1.5 * 2^23 rounds an `f32` of magnitude below 2^22 to an integer.
pub(crate) const ROUND: f32 = 12_582_912.0;
pub(crate) const MIN_X: f32 = -87.3;
pub(crate) const MAX_X: f32 = 88.0;

/// The Taylor coefficients of `e^r`.
pub(crate) const C: [f32; 8] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
];

/// `e^x`, within 2 ulp for `x` in [-87.3, 88]; 0 below, `e^88` above (clamped); NaN for NaN.
#[inline]
#[must_use]
pub fn exp(x: f32) -> f32 {
    // f32::clamp is two comparisons (single min/max instructions; f32::max/min would add NaN
    // fix-ups that cost more than the polynomial); NaN stays NaN.
    let xc = x.clamp(MIN_X, MAX_X);
    let big = xc * LOG2_E + ROUND;
    let n = big - ROUND;
    // The low mantissa bits of `big` hold n: no float-to-int conversion needed.
    let n_int = big.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    let r = (xc - n * LN2_HI) - n * LN2_LO;
    // Estrin's scheme: the same polynomial with a short dependency chain (no FMA on the
    // baseline x86-64 target, so Horner's 7 dependent multiply-adds would dominate).
    let r2 = r * r;
    let r4 = r2 * r2;
    let p01 = C[0] + C[1] * r;
    let p23 = C[2] + C[3] * r;
    let p45 = C[4] + C[5] * r;
    let p67 = C[6] + C[7] * r;
    let p = (p01 + p23 * r2) + (p45 + p67 * r2) * r4;
    // n is in [-126, 127] after the clamp, so the biased exponent is in [1, 254].
    let scale = f32::from_bits(((n_int + 127) as u32) << 23);
    if x < MIN_X { 0.0 } else { p * scale }
}

#[cfg(test)]
mod tests {
    use super::exp;

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    #[test]
    fn within_two_ulp_of_f64_exp() {
        let mut worst = 0;
        let mut x = -87.0f32;
        while x < 88.0 {
            let want = f64::from(x).exp() as f32;
            worst = worst.max(ulps(exp(x), want));
            x += 0.000_37;
        }
        assert!(worst <= 2, "worst error {worst} ulp");
    }

    #[test]
    fn exact_points_and_limits() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-200.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert!(exp(-87.0) > 0.0);
        assert!((exp(1.0) - std::f32::consts::E).abs() <= f32::EPSILON * 4.0);
    }
}
