//! Shared helpers: a tiny RNG, random maps and images, the exact f64 bilinear reference.
#![allow(dead_code)]

pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn byte(&mut self) -> u8 {
        (self.next_u64() >> 56) as u8
    }
}

/// Random map: mostly positions in `[-1.5, w + 0.5]`, some exactly on the half-pixel edge,
/// some NaN.
pub fn random_map(rng: &mut Rng, n: usize, sw: usize, sh: usize) -> Vec<[f32; 2]> {
    (0..n)
        .map(|_| {
            let r = rng.f64();
            if r < 0.03 {
                [f32::NAN, 1.0]
            } else if r < 0.05 {
                [-0.5, sh as f32 - 0.5]
            } else if r < 0.07 {
                [sw as f32 - 0.5, (rng.f64() * sh as f64) as f32]
            } else {
                [
                    (rng.f64() * (sw as f64 + 2.0) - 1.5) as f32,
                    (rng.f64() * (sh as f64 + 2.0) - 1.5) as f32,
                ]
            }
        })
        .collect()
}

pub fn random_bytes(rng: &mut Rng, n: usize) -> Vec<u8> {
    (0..n).map(|_| rng.byte()).collect()
}

/// Position inside the image (half-pixel rule), clamped to `[0, n - 1]`, or None (border).
pub fn clamp_pos(x: f32, y: f32, w: usize, h: usize) -> Option<(f64, f64)> {
    let (x, y) = (f64::from(x), f64::from(y));
    if x >= -0.5 && x <= w as f64 - 0.5 && y >= -0.5 && y <= h as f64 - 0.5 {
        Some((x.clamp(0.0, w as f64 - 1.0), y.clamp(0.0, h as f64 - 1.0)))
    } else {
        None
    }
}

/// Exact bilinear of `get(x, y)` at a clamped position inside `[0, w-1] x [0, h-1]`.
pub fn bilinear(x: f64, y: f64, w: usize, h: usize, get: impl Fn(usize, usize) -> f64) -> f64 {
    let x0 = (x.floor() as usize).min(w - 2);
    let y0 = (y.floor() as usize).min(h - 2);
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let top = get(x0, y0) * (1.0 - fx) + get(x0 + 1, y0) * fx;
    let bot = get(x0, y0 + 1) * (1.0 - fx) + get(x0 + 1, y0 + 1) * fx;
    top * (1.0 - fy) + bot * fy
}
