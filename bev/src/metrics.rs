//! Quality measures of a BEV against the exact truth (tests, the demo): PSNR, geometric error
//! by local image registration, gaps, and steps at the seams.

use crate::table::BevMaps;

/// Quality of one BEV frame against its truth, over the measured pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quality {
    /// Peak signal-to-noise ratio, dB (8-bit peak).
    pub psnr_db: f64,
    /// Mean local displacement, BEV pixels.
    pub geom_mean_px: f64,
    /// Largest local displacement, BEV pixels.
    pub geom_max_px: f64,
    /// Registration blocks measured.
    pub blocks: usize,
    /// Measured pixels that are black (0, 0, 0): gaps.
    pub gaps: usize,
    /// Mean |change of the error| between neighbours across seams (where the dominant camera
    /// changes), 8-bit levels.
    pub seam_step: f64,
    /// The same over all neighbouring pixel pairs.
    pub interior_step: f64,
    /// Pixels measured.
    pub pixels: usize,
}

/// The pixels to measure: covered by some camera, not on the footprint, at least `margin`
/// pixels from the BEV border.
#[must_use]
pub fn measured_mask(maps: &BevMaps, margin: usize) -> Vec<bool> {
    let (w, h) = (maps.width, maps.height);
    (0..w * h)
        .map(|p| {
            let (u, v) = (p % w, p / w);
            u >= margin
                && v >= margin
                && u + margin < w
                && v + margin < h
                && !maps.footprint[p]
                && maps.weights_q.iter().any(|q| q[p] > 0)
        })
        .collect()
}

/// The camera with the largest weight at each pixel (`u8::MAX` where none).
#[must_use]
pub fn dominant(maps: &BevMaps) -> Vec<u8> {
    (0..maps.width * maps.height)
        .map(|p| {
            let mut best = (0u16, u8::MAX);
            for (c, q) in maps.weights_q.iter().enumerate() {
                if q[p] > best.0 {
                    best = (q[p], c as u8);
                }
            }
            best.1
        })
        .collect()
}

fn luma(p: [f32; 3]) -> f64 {
    0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])
}

/// Measures `bev` (RGB8) against `truth` over `mask`; `maps` tells the seams.
#[must_use]
pub fn measure(bev: &[u8], truth: &[[f32; 3]], maps: &BevMaps, mask: &[bool]) -> Quality {
    let (w, h) = (maps.width, maps.height);
    let px = |p: usize| [bev[3 * p], bev[3 * p + 1], bev[3 * p + 2]].map(f32::from);
    let mut se = 0.0;
    let mut n = 0usize;
    let mut gaps = 0usize;
    for p in 0..w * h {
        if !mask[p] {
            continue;
        }
        let b = px(p);
        if b == [0.0; 3] {
            gaps += 1;
        }
        for k in 0..3 {
            se += (f64::from(b[k]) - f64::from(truth[p][k])).powi(2);
        }
        n += 1;
    }
    let mse = se / (3 * n.max(1)) as f64;
    let psnr_db = 10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10();

    // Geometric error: one Lucas-Kanade step per block (bev(x) ~ truth(x + d)).
    let block = 16;
    let (mut sum_d, mut max_d, mut blocks) = (0.0f64, 0.0f64, 0usize);
    for by in (1..h.saturating_sub(block + 1)).step_by(block) {
        for bx in (1..w.saturating_sub(block + 1)).step_by(block) {
            let (mut gxx, mut gxy, mut gyy, mut bx_, mut by_) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let mut all = true;
            'blk: for y in by..by + block {
                for x in bx..bx + block {
                    let p = y * w + x;
                    if !(mask[p] && mask[p - 1] && mask[p + 1] && mask[p - w] && mask[p + w]) {
                        all = false;
                        break 'blk;
                    }
                    let gx = (luma(truth[p + 1]) - luma(truth[p - 1])) / 2.0;
                    let gy = (luma(truth[p + w]) - luma(truth[p - w])) / 2.0;
                    let e = luma(px(p)) - luma(truth[p]);
                    gxx += gx * gx;
                    gxy += gx * gy;
                    gyy += gy * gy;
                    bx_ += gx * e;
                    by_ += gy * e;
                }
            }
            let det = gxx * gyy - gxy * gxy;
            let tr = gxx + gyy;
            // Skip blocks without texture in both directions.
            if !all || det <= 1e-3 * tr * tr || tr < 1.0 * (block * block) as f64 {
                continue;
            }
            let dx = (gyy * bx_ - gxy * by_) / det;
            let dy = (gxx * by_ - gxy * bx_) / det;
            let d = dx.hypot(dy);
            sum_d += d;
            max_d = max_d.max(d);
            blocks += 1;
        }
    }

    // Seams: neighbour differences of the error image.
    let dom = dominant(maps);
    let err = |p: usize| {
        let b = px(p);
        [0, 1, 2].map(|k| f64::from(b[k]) - f64::from(truth[p][k]))
    };
    let (mut seam, mut seam_n, mut all_s, mut all_n) = (0.0, 0usize, 0.0, 0usize);
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            for q in [(x + 1 < w).then(|| p + 1), (y + 1 < h).then(|| p + w)]
                .into_iter()
                .flatten()
            {
                if !(mask[p] && mask[q]) {
                    continue;
                }
                let (ep, eq) = (err(p), err(q));
                let d = (0..3).map(|k| (ep[k] - eq[k]).abs()).sum::<f64>() / 3.0;
                all_s += d;
                all_n += 1;
                if dom[p] != dom[q] {
                    seam += d;
                    seam_n += 1;
                }
            }
        }
    }
    Quality {
        psnr_db,
        geom_mean_px: sum_d / blocks.max(1) as f64,
        geom_max_px: max_d,
        blocks,
        gaps,
        seam_step: seam / seam_n.max(1) as f64,
        interior_step: all_s / all_n.max(1) as f64,
        pixels: n,
    }
}
