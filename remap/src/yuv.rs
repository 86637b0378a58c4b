//! Integer Y'CbCr (limited range) to RGB conversion.

/// Y'CbCr matrix of YUYV / NV12 sources (both limited range: Y' 16..235, Cb/Cr 16..240).
///
/// Exact integer conversion, on interpolated values kept with 7 fractional bits
/// (`Y7 = 128 * Y'`, likewise `U7`, `V7`):
///
/// ```text
/// y = Y7 - 16 * 128,  u = U7 - 128 * 128,  v = V7 - 128 * 128          (i32)
/// R = clamp((CY * y + CRV * v           + 2^19) >> 20, 0, 255)
/// G = clamp((CY * y - CGU * u - CGV * v + 2^19) >> 20, 0, 255)
/// B = clamp((CY * y + CBU * u           + 2^19) >> 20, 0, 255)
/// ```
///
/// with coefficients in Q13 (`round(c * 8192)`), `>>` arithmetic:
///
/// | matrix | CY | CRV | CGU | CGV | CBU |
/// |---|---|---|---|---|---|
/// | BT.601 | 9539 (1.16438) | 13075 (1.59603) | 3209 (0.39176) | 6660 (0.81297) | 16525 (2.01723) |
/// | BT.709 | 9539 (1.16438) | 14686 (1.79274) | 1747 (0.21325) | 4366 (0.53291) | 17305 (2.11240) |
///
/// (`CY = 255/219`, `CRV = 2 (1 - Kr) 255/224`, `CBU = 2 (1 - Kb) 255/224`,
/// `CGU = 2 Kb (1 - Kb) / Kg * 255/224`, `CGV = 2 Kr (1 - Kr) / Kg * 255/224`; BT.601
/// `Kr = 0.299, Kb = 0.114`, BT.709 `Kr = 0.2126, Kb = 0.0722`.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum YuvMatrix {
    /// ITU-R BT.601, limited range (the default: SD video, most USB cameras' YUYV).
    #[default]
    Bt601,
    /// ITU-R BT.709, limited range (HD video).
    Bt709,
}

/// Q13 coefficients `[CY, CRV, CGU, CGV, CBU]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Coeffs {
    pub(crate) cy: i32,
    pub(crate) crv: i32,
    pub(crate) cgu: i32,
    pub(crate) cgv: i32,
    pub(crate) cbu: i32,
}

impl YuvMatrix {
    /// `(Kr, Kb)` of the matrix.
    pub fn kr_kb(self) -> (f64, f64) {
        match self {
            YuvMatrix::Bt601 => (0.299, 0.114),
            YuvMatrix::Bt709 => (0.2126, 0.0722),
        }
    }

    /// The exact (floating-point) limited-range conversion of 8-bit-scaled `y, u, v` (which may
    /// be fractional) to unclamped `[r, g, b]`; the reference the integer conversion follows.
    pub fn to_rgb_f64(self, y: f64, u: f64, v: f64) -> [f64; 3] {
        let (kr, kb) = self.kr_kb();
        let kg = 1.0 - kr - kb;
        let ys = (y - 16.0) * 255.0 / 219.0;
        let us = (u - 128.0) * 255.0 / 224.0;
        let vs = (v - 128.0) * 255.0 / 224.0;
        [
            ys + 2.0 * (1.0 - kr) * vs,
            ys - 2.0 * kb * (1.0 - kb) / kg * us - 2.0 * kr * (1.0 - kr) / kg * vs,
            ys + 2.0 * (1.0 - kb) * us,
        ]
    }

    pub(crate) fn coeffs(self) -> Coeffs {
        let (kr, kb) = self.kr_kb();
        let kg = 1.0 - kr - kb;
        let q = |c: f64| (c * 8192.0).round() as i32;
        let s = 255.0 / 224.0;
        Coeffs {
            cy: q(255.0 / 219.0),
            crv: q(2.0 * (1.0 - kr) * s),
            cgu: q(2.0 * kb * (1.0 - kb) / kg * s),
            cgv: q(2.0 * kr * (1.0 - kr) / kg * s),
            cbu: q(2.0 * (1.0 - kb) * s),
        }
    }
}

impl Coeffs {
    /// Converts Q7 `y, u, v` to RGB with 7 fractional bits (`0..=255 * 128`), for blending.
    #[inline(always)]
    pub(crate) fn rgb_q7(&self, y7: u32, u7: u32, v7: u32) -> [u32; 3] {
        let y = (y7 as i32 - 16 * 128) * self.cy;
        let u = u7 as i32 - 128 * 128;
        let v = v7 as i32 - 128 * 128;
        let f = |s: i32| ((s + (1 << 12)) >> 13).clamp(0, 255 * 128) as u32;
        [
            f(y + self.crv * v),
            f(y - self.cgu * u - self.cgv * v),
            f(y + self.cbu * u),
        ]
    }

    /// Converts Q7 `y, u, v` to 8-bit RGB.
    #[inline(always)]
    pub(crate) fn rgb8(&self, y7: u32, u7: u32, v7: u32) -> [u8; 3] {
        let y = (y7 as i32 - 16 * 128) * self.cy;
        let u = u7 as i32 - 128 * 128;
        let v = v7 as i32 - 128 * 128;
        let f = |s: i32| ((s + (1 << 19)) >> 20).clamp(0, 255) as u8;
        [
            f(y + self.crv * v),
            f(y - self.cgu * u - self.cgv * v),
            f(y + self.cbu * u),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_coefficients() {
        let c = YuvMatrix::Bt601.coeffs();
        assert_eq!(
            [c.cy, c.crv, c.cgu, c.cgv, c.cbu],
            [9539, 13075, 3209, 6660, 16525]
        );
        let c = YuvMatrix::Bt709.coeffs();
        assert_eq!(
            [c.cy, c.crv, c.cgu, c.cgv, c.cbu],
            [9539, 14686, 1747, 4366, 17305]
        );
    }
}
