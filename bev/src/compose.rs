//! Per frame: remap each camera's packed table, estimate the gains from the overlaps, write
//! single-camera runs (scaled by their camera's gain) and blend the overlaps. No allocation.
//!
//! Gains: for every pair of cameras sharing blended pixels, the per-channel means `m_a`, `m_b`
//! over the shared pixels (samples with a value below 8 or above 247 skipped) give one equation
//! `l_a - l_b = ln m_b - ln m_a` in the log gains `l`, weighted by the sample count; the least
//! squares solution with the gauge `sum l = 0` (the geometric mean gain is 1) is smoothed over
//! time (`l = s l_prev + (1 - s) l_new`) and clamped to `+-ln gain_max`.

use panoptes_remap::{RemapOptions, Remapper, SrcImage};

use crate::kernels;
use crate::rig::BlendParams;
use crate::scalar::{GAIN_BITS, Tap};
use crate::table::{PACK_COLS, Tables};
use crate::{BevError, MAX_CAMERAS};
/// Fewest usable samples a pair needs to take part in the estimate.
const MIN_PAIR_SAMPLES: u64 = 64;

/// The BEV compositor: a remapper, the current tables and the gain state.
#[derive(Debug)]
pub struct Compositor {
    tables: Tables,
    remapper: Remapper,
    params: BlendParams,
    log_gain: Option<[[f64; 3]; MAX_CAMERAS]>,
    gains: [[f32; 3]; MAX_CAMERAS],
}

impl Compositor {
    /// A compositor running `tables` with `threads` remap threads.
    pub fn new(tables: Tables, params: BlendParams, threads: usize) -> Result<Self, BevError> {
        let remapper = Remapper::new(RemapOptions {
            threads: threads.max(1),
            ..RemapOptions::default()
        })?;
        Ok(Compositor {
            tables,
            remapper,
            params,
            log_gain: None,
            gains: [[1.0; 3]; MAX_CAMERAS],
        })
    }

    /// The current tables.
    #[must_use]
    pub fn tables(&self) -> &Tables {
        &self.tables
    }

    /// Swaps in new tables (built elsewhere); returns the old ones (to be dropped elsewhere).
    /// The gain state is kept when the camera count is unchanged.
    pub fn replace_tables(&mut self, tables: Tables) -> Tables {
        if tables.cams.len() != self.tables.cams.len() {
            self.log_gain = None;
            self.gains = [[1.0; 3]; MAX_CAMERAS];
        }
        std::mem::replace(&mut self.tables, tables)
    }

    /// Changes the blend and gain settings (a reloaded rig).
    pub fn set_params(&mut self, params: BlendParams) {
        self.params = params;
    }

    /// Output bytes per frame (RGB8).
    #[must_use]
    pub fn frame_len(&self) -> usize {
        self.tables.width * self.tables.height * 3
    }

    /// The gains applied to the last frame, `[camera][channel]`.
    #[must_use]
    pub fn gains(&self) -> &[[f32; 3]] {
        &self.gains[..self.tables.cams.len()]
    }

    /// Composes one BEV frame into `out` (RGB8, tight rows, [`Self::frame_len`] bytes).
    /// `source(i)` gives camera `i`'s image (RGB8, YUYV or NV12, of the size its table
    /// expects). Never allocates.
    pub fn compose<'a>(
        &mut self,
        source: impl FnMut(usize) -> Result<SrcImage<'a>, BevError>,
        out: &mut [u8],
    ) -> Result<(), BevError> {
        self.compose_at(panoptes_simd::selected(), source, out)
    }

    /// [`Self::compose`] with the compositor's kernels at `level` (at most; the remaps follow
    /// the remapper's own choice). Every level gives the same bytes.
    pub(crate) fn compose_at<'a>(
        &mut self,
        level: panoptes_simd::Level,
        mut source: impl FnMut(usize) -> Result<SrcImage<'a>, BevError>,
        out: &mut [u8],
    ) -> Result<(), BevError> {
        if out.len() != self.frame_len() {
            return Err(BevError::OutputSize {
                got: out.len(),
                need: self.frame_len(),
            });
        }
        let t = &mut self.tables;
        for (i, cam) in t.cams.iter_mut().enumerate() {
            let src = source(i)?;
            if src.format().output_bytes_per_pixel() != 3 {
                return Err(BevError::Input(
                    "bev needs RGB8, YUYV or NV12 camera frames",
                ));
            }
            if (src.width(), src.height()) != t.src_sizes[i] {
                return Err(BevError::Input("camera frame size differs from its table"));
            }
            self.remapper
                .remap(&cam.lut, &src, &mut cam.buf, PACK_COLS * 3)
                .map_err(|_| BevError::Input("remap failed"))?;
        }
        if self.params.gain {
            estimate_gains(t, &self.params, &mut self.log_gain, &mut self.gains);
        }
        let one = 1u32 << GAIN_BITS;
        let q = |g: f32| (f64::from(g) * f64::from(one)).round() as u32;
        let gq: [[u32; 3]; MAX_CAMERAS] = core::array::from_fn(|c| self.gains[c].map(q));
        // Single-camera runs.
        for (c, cam) in t.cams.iter().enumerate() {
            let unity = gq[c].iter().all(|&g| g == one);
            for r in &cam.runs {
                let (s, len, p) = (
                    r.start as usize * 3,
                    r.len as usize * 3,
                    r.packed as usize * 3,
                );
                let dst = &mut out[s..s + len];
                let src = &cam.buf[p..p + len];
                if unity {
                    dst.copy_from_slice(src);
                } else {
                    kernels::scale_at(level, dst, src, gq[c]);
                }
            }
        }
        // Blended pixels: sum of weight * gain * sample, per group of cameras.
        for g in &t.groups {
            let mut taps = [Tap::default(); MAX_CAMERAS];
            for (k, (&c, tap)) in g.cams.iter().zip(&mut taps).enumerate() {
                *tap = Tap {
                    buf: &t.cams[c].buf,
                    off: &g.off[k],
                    weight: &g.weight[k],
                    gain: gq[c],
                };
            }
            kernels::blend_at(level, &taps[..g.cams.len()], &g.out, out);
        }
        for &(start, len, colour) in &t.fills {
            let s = start as usize * 3;
            for px in out[s..s + len as usize * 3].chunks_exact_mut(3) {
                px.copy_from_slice(&colour);
            }
        }
        Ok(())
    }
}

/// Updates the smoothed log gains from the pairs' overlap means.
fn estimate_gains(
    t: &Tables,
    params: &BlendParams,
    state: &mut Option<[[f64; 3]; MAX_CAMERAS]>,
    gains: &mut [[f32; 3]; MAX_CAMERAS],
) {
    let nc = t.cams.len();
    if nc < 2 {
        return;
    }
    // Normal equations per channel: A l = b.
    let mut a = [[0f64; MAX_CAMERAS]; MAX_CAMERAS];
    let mut b = [[0f64; MAX_CAMERAS]; 3];
    let mut total = 0f64;
    for pair in &t.pairs {
        let (ba, bb) = (&t.cams[pair.a].buf, &t.cams[pair.b].buf);
        let mut sa = [0u64; 3];
        let mut sb = [0u64; 3];
        let mut n = 0u64;
        for (&ia, &ib) in pair.ia.iter().zip(&pair.ib) {
            let pa = &ba[ia as usize * 3..ia as usize * 3 + 3];
            let pb = &bb[ib as usize * 3..ib as usize * 3 + 3];
            if pa.iter().chain(pb).all(|&v| (8..=247).contains(&v)) {
                for k in 0..3 {
                    sa[k] += u64::from(pa[k]);
                    sb[k] += u64::from(pb[k]);
                }
                n += 1;
            }
        }
        if n < MIN_PAIR_SAMPLES {
            continue;
        }
        let wgt = n as f64;
        total += wgt;
        a[pair.a][pair.a] += wgt;
        a[pair.b][pair.b] += wgt;
        a[pair.a][pair.b] -= wgt;
        a[pair.b][pair.a] -= wgt;
        for k in 0..3 {
            let r = (sb[k].max(1) as f64).ln() - (sa[k].max(1) as f64).ln();
            b[k][pair.a] += wgt * r;
            b[k][pair.b] -= wgt * r;
        }
    }
    if total <= 0.0 {
        return;
    }
    // Gauge (sum l = 0) and a small ridge for cameras without overlaps.
    for (i, row) in a.iter_mut().enumerate().take(nc) {
        for (j, v) in row.iter_mut().enumerate().take(nc) {
            *v += total / nc as f64;
            if i == j {
                *v += 1e-6 * total;
            }
        }
    }
    let lim = params.gain_max.ln();
    let mut measured = [[0f64; 3]; MAX_CAMERAS];
    for k in 0..3 {
        let Some(l) = solve(&a, &b[k], nc) else {
            return;
        };
        for c in 0..nc {
            measured[c][k] = l[c].clamp(-lim, lim);
        }
    }
    let s = params.gain_smoothing;
    let smoothed = match state {
        None => measured,
        Some(prev) => core::array::from_fn(|c| {
            core::array::from_fn(|k| (s * prev[c][k] + (1.0 - s) * measured[c][k]).clamp(-lim, lim))
        }),
    };
    *state = Some(smoothed);
    for c in 0..nc {
        for k in 0..3 {
            gains[c][k] = smoothed[c][k].exp() as f32;
        }
    }
}

/// Gaussian elimination with partial pivoting on the leading `n x n` block.
fn solve(
    a: &[[f64; MAX_CAMERAS]; MAX_CAMERAS],
    b: &[f64; MAX_CAMERAS],
    n: usize,
) -> Option<[f64; MAX_CAMERAS]> {
    let mut m = *a;
    let mut x = *b;
    for col in 0..n {
        let piv = (col..n).max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))?;
        if m[piv][col].abs() < 1e-12 {
            return None;
        }
        m.swap(col, piv);
        x.swap(col, piv);
        let pivot_row = m[col];
        for r in col + 1..n {
            let f = m[r][col] / pivot_row[col];
            for (v, p) in m[r][col..n].iter_mut().zip(&pivot_row[col..n]) {
                *v -= f * p;
            }
            x[r] -= f * x[col];
        }
    }
    for r in (0..n).rev() {
        let mut s = x[r];
        for c in r + 1..n {
            s -= m[r][c] * x[c];
        }
        x[r] = s / m[r][r];
    }
    Some(x)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;
    use crate::sim;
    use panoptes_remap::PixelFormat;
    use panoptes_simd::Level;

    #[test]
    fn every_level_composes_the_same_frame() {
        let (w, h) = (160usize, 100usize);
        let rig = sim::sim_rig(w as u32, h as u32, 0.1);
        let frames: Vec<Vec<u8>> = rig
            .cameras
            .iter()
            .zip([1.06f32, 0.93, 1.1, 0.922])
            .map(|(c, g)| {
                let mut f = vec![0u8; w * h * 3];
                sim::SurroundRenderer::new(c, 0.0)
                    .render(0, g, &mut f)
                    .unwrap();
                f
            })
            .collect();
        let levels: Vec<Level> = panoptes_simd::available()
            .into_iter()
            .map(kernels::effective)
            .collect();
        let mut results = Vec::new();
        for &l in levels.iter().chain(&[Level::Scalar]) {
            let mut bev = Compositor::new(Tables::build(&rig, 1).unwrap(), rig.blend, 1).unwrap();
            assert!(bev.tables().blended_pixels() > 100);
            let mut out = vec![0u8; bev.frame_len()];
            // Several frames: the gains move away from 1 (scaled runs).
            for _ in 0..3 {
                bev.compose_at(
                    l,
                    |i| {
                        Ok(SrcImage::packed(
                            PixelFormat::Rgb8,
                            &frames[i],
                            w,
                            h,
                            w * 3,
                        )?)
                    },
                    &mut out,
                )
                .unwrap();
            }
            assert!(bev.gains().iter().flatten().any(|&g| g != 1.0));
            results.push((l, out));
        }
        let (_, want) = results.last().unwrap();
        for (l, got) in &results {
            assert!(got == want, "{l} differs from scalar");
        }
    }

    #[test]
    fn solve_small_system() {
        let mut a = [[0f64; MAX_CAMERAS]; MAX_CAMERAS];
        a[0][0] = 2.0;
        a[0][1] = 1.0;
        a[1][0] = 1.0;
        a[1][1] = 3.0;
        let mut b = [0f64; MAX_CAMERAS];
        b[0] = 3.0;
        b[1] = 5.0;
        let x = solve(&a, &b, 2).unwrap_or([f64::NAN; MAX_CAMERAS]);
        assert!((x[0] - 0.8).abs() < 1e-12 && (x[1] - 1.4).abs() < 1e-12);
    }
}
