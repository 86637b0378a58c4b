//! From a rig to lookup tables: per BEV pixel the ground point, each camera's source pixel
//! through its lens model, the overlap weights; then the packed fixed-point tables the
//! [`crate::Compositor`] runs.
//!
//! Weights: for camera `c` seeing ground point `P` at source pixel `p`,
//! `raw_c = ramp(margin_angle / feather_deg) * ramp(margin_px / feather_px)
//!   * exp(-theta / angle_scale_deg) / range^range_power`
//! with `ramp(t) = 3t^2 - 2t^3` on `[0, 1]`, `margin_angle` the angle left to the lens's field of
//! view edge, `margin_px` the distance to the image border, `theta` the angle from the optical
//! axis, `range = |P - centre_c|`: the camera that sees the point nearer its image centre and
//! from nearer (the finer ground resolution) dominates; far from the vehicle, where the ranges
//! become alike, the angles still decide, so seams are wedges of about
//! `angle_scale_deg * ln 3` around the direction where two cameras' angles are equal. Each camera's share `s_c = raw_c / sum raw`
//! is then sharpened to `ramp((s_c - 0.5 + band / 2) / band)` (`blend_band`, default 0.5), so
//! only pixels where the shares are within the band are blended; everything is continuous (zero at each
//! camera's coverage edge, smooth across the band), so seams have no steps. Normalised per
//! pixel, weights below 1/512 dropped, then 15-bit fixed point summing exactly to 1
//! ([`panoptes_remap::normalize_weights`]).

use panoptes_optics::nalgebra::Vector3;
use panoptes_remap::{Lut, WEIGHT_ONE, normalize_weights};

use crate::BevError;
use crate::rig::Rig;

/// Width of the packed per-camera tables, pixels.
pub(crate) const PACK_COLS: usize = 1024;
/// Most samples per camera pair the gain estimate reads per frame.
const MAX_PAIR_SAMPLES: usize = 16384;
/// Bytes after each packed buffer's pixels.
pub(crate) const BUF_SLACK: usize = 4;

/// Float maps and weights of every camera over the BEV grid.
#[derive(Debug, Clone)]
pub struct BevMaps {
    /// BEV width.
    pub width: usize,
    /// BEV height.
    pub height: usize,
    /// Per camera (rig order): source pixel `[x, y]` per BEV pixel, NaN where unused.
    pub maps: Vec<Vec<[f32; 2]>>,
    /// Per camera: weight per BEV pixel (fixed-point exact: multiples of 2^-15, summing to 1
    /// where any camera sees the ground, 0 elsewhere).
    pub weights: Vec<Vec<f32>>,
    /// Per camera: the fixed-point weights (`WEIGHT_ONE` = 1).
    pub weights_q: Vec<Vec<u16>>,
    /// Per BEV pixel: on the vehicle footprint.
    pub footprint: Vec<bool>,
}

fn ramp(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl BevMaps {
    /// Builds the maps of `rig` (about 0.1 us per pixel and camera) on `threads` threads.
    pub fn build(rig: &Rig, threads: usize) -> Result<BevMaps, BevError> {
        let g = rig.grid;
        let (w, h) = (g.width() as usize, g.height() as usize);
        let n = w * h;
        let nc = rig.cameras.len();
        if let Some(c) = rig.cameras.iter().find(|c| !c.pose_given) {
            return Err(BevError::NoPose {
                camera: c.name.clone(),
            });
        }
        let mut maps = vec![vec![[f32::NAN; 2]; n]; nc];
        let mut raw = vec![vec![0f32; n]; nc];
        let mut footprint = vec![false; n];
        let b = rig.blend;
        let threads = threads.clamp(1, 16);
        let rows_per = h.div_ceil(threads).max(1);
        // Per camera, rows split across threads.
        for (ci, cam) in rig.cameras.iter().enumerate() {
            let m = &cam.model;
            let inv = cam.pose.vehicle_from_cam.inverse();
            let centre = cam.pose.centre();
            let (cw, ch) = (f64::from(m.width()), f64::from(m.height()));
            let max_angle = m.max_angle();
            let work = |v0: usize, map: &mut [[f32; 2]], raw: &mut [f32], fp: &mut [bool]| {
                for (k, ((mp, r), f)) in map
                    .iter_mut()
                    .zip(raw.iter_mut())
                    .zip(fp.iter_mut())
                    .enumerate()
                {
                    let (u, v) = (k % w, v0 + k / w);
                    let (x, y) = g.grid_point(u, v);
                    if rig.vehicle.is_some_and(|fpt| fpt.contains(x, y)) {
                        *f = true;
                        continue;
                    }
                    let p = Vector3::new(x, y, rig.ground_z_m);
                    let pc = inv * panoptes_optics::nalgebra::Point3::from(p);
                    let pc = pc.coords;
                    let Some(px) = m.project(&pc) else { continue };
                    if !(px.x >= -0.5 && px.x <= cw - 0.5 && px.y >= -0.5 && px.y <= ch - 0.5) {
                        continue;
                    }
                    let theta = (pc.z / pc.norm()).clamp(-1.0, 1.0).acos();
                    let m_ang = (max_angle - theta).to_degrees() / b.feather_deg;
                    let m_px = (px.x + 0.5)
                        .min(cw - 0.5 - px.x)
                        .min(px.y + 0.5)
                        .min(ch - 0.5 - px.y)
                        / b.feather_px;
                    let range = (p - centre).norm().max(1e-3);
                    let wgt =
                        ramp(m_ang) * ramp(m_px) * (-theta.to_degrees() / b.angle_scale_deg).exp()
                            / range.powf(b.range_power);
                    if wgt > 0.0 && wgt.is_finite() {
                        *mp = [px.x as f32, px.y as f32];
                        *r = wgt as f32;
                    }
                }
            };
            std::thread::scope(|s| -> Result<(), BevError> {
                let mut handles = Vec::new();
                for (band, ((map, raw), fp)) in maps[ci]
                    .chunks_mut(rows_per * w)
                    .zip(raw[ci].chunks_mut(rows_per * w))
                    .zip(footprint.chunks_mut(rows_per * w))
                    .enumerate()
                {
                    let work = &work;
                    handles.push(
                        std::thread::Builder::new()
                            .name(format!("bev-map-{band}"))
                            .spawn_scoped(s, move || work(band * rows_per, map, raw, fp))
                            .map_err(BevError::Spawn)?,
                    );
                }
                for hd in handles {
                    hd.join().map_err(|_| BevError::MapThreadPanicked)?;
                }
                Ok(())
            })?;
        }
        // Shares, sharpened into the blend band, weights below 1/512 dropped, normalised
        // again in fixed point.
        let (lo, hi) = (0.5 - b.blend_band / 2.0, 0.5 + b.blend_band / 2.0);
        for p in 0..n {
            let total: f64 = raw.iter().map(|r| f64::from(r[p])).sum();
            if total <= 0.0 {
                continue;
            }
            let mut sharp_total = 0.0;
            for r in raw.iter_mut() {
                let share = f64::from(r[p]) / total;
                let w = ramp((share - lo) / (hi - lo));
                r[p] = w as f32;
                sharp_total += w;
            }
            for r in raw.iter_mut() {
                if sharp_total <= 0.0 || f64::from(r[p]) / sharp_total < 1.0 / 512.0 {
                    r[p] = 0.0;
                }
            }
        }
        let mut weights_q = vec![vec![0u16; n]; nc];
        {
            let raw_refs: Vec<&[f32]> = raw.iter().map(Vec::as_slice).collect();
            let mut out_refs: Vec<&mut [u16]> =
                weights_q.iter_mut().map(Vec::as_mut_slice).collect();
            normalize_weights(&raw_refs, &mut out_refs)?;
        }
        let mut weights = vec![vec![0f32; n]; nc];
        for c in 0..nc {
            for p in 0..n {
                let q = weights_q[c][p];
                weights[c][p] = f32::from(q) / f32::from(WEIGHT_ONE);
                if q == 0 {
                    maps[c][p] = [f32::NAN; 2];
                }
            }
        }
        Ok(BevMaps {
            width: w,
            height: h,
            maps,
            weights,
            weights_q,
            footprint,
        })
    }

    /// Fraction of non-footprint BEV pixels some camera covers.
    #[must_use]
    pub fn coverage(&self) -> f64 {
        let mut covered = 0usize;
        let mut total = 0usize;
        for p in 0..self.width * self.height {
            if self.footprint[p] {
                continue;
            }
            total += 1;
            if self.weights_q.iter().any(|w| w[p] > 0) {
                covered += 1;
            }
        }
        covered as f64 / total.max(1) as f64
    }
}

impl crate::rig::BevGrid {
    /// Ground point of integer BEV pixel `(u, v)`.
    #[inline]
    #[must_use]
    pub fn grid_point(&self, u: usize, v: usize) -> (f64, f64) {
        self.ground(u as f64, v as f64)
    }
}

/// Output pixels `start..start + len` taken from one camera alone, from its packed buffer at
/// `packed`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Run {
    pub(crate) start: u32,
    pub(crate) len: u32,
    pub(crate) packed: u32,
}

/// The output pixels blended from one set of cameras, in structure-of-arrays form for the
/// blend kernels (`crate::kernels`): pixel `j` is `sum_c weight[c][j] * gain_c * sample_c`.
#[derive(Debug, Default)]
pub(crate) struct BlendGroup {
    /// The cameras, in increasing order (at least two).
    pub(crate) cams: Vec<usize>,
    /// Output pixel indices.
    pub(crate) out: Vec<u32>,
    /// Per camera of `cams`, the byte offset of each pixel's sample in its packed buffer.
    pub(crate) off: Vec<Vec<u32>>,
    /// Per camera of `cams`, each pixel's weight (Q15, summing to 1 over the cameras).
    pub(crate) weight: Vec<Vec<u32>>,
}

/// One camera's packed table and what to do with its samples.
#[derive(Debug)]
pub(crate) struct CamTable {
    pub(crate) lut: Lut,
    pub(crate) runs: Vec<Run>,
    /// The packed buffer (RGB8, `PACK_COLS` per row, then [`BUF_SLACK`] bytes the remap never
    /// writes, so the blend kernels may read 4 bytes at any sample).
    pub(crate) buf: Vec<u8>,
}

/// Pixels two cameras both see, for the gain estimate: packed indices in each.
#[derive(Debug)]
pub(crate) struct Pair {
    pub(crate) a: usize,
    pub(crate) b: usize,
    pub(crate) ia: Vec<u32>,
    pub(crate) ib: Vec<u32>,
}

/// Everything the compositor needs for one rig and one set of input sizes (built off the hot
/// path, swapped in whole).
#[derive(Debug)]
pub struct Tables {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) src_sizes: Vec<(usize, usize)>,
    pub(crate) cams: Vec<CamTable>,
    pub(crate) groups: Vec<BlendGroup>,
    /// Output runs with no camera: `(start, len, colour)`.
    pub(crate) fills: Vec<(u32, u32, [u8; 3])>,
    pub(crate) pairs: Vec<Pair>,
}

impl Tables {
    /// Builds the tables of `rig` (its cameras' sizes are the input sizes).
    pub fn build(rig: &Rig, threads: usize) -> Result<Tables, BevError> {
        let maps = BevMaps::build(rig, threads)?;
        Tables::from_maps(rig, &maps)
    }

    /// Builds the tables from already built maps.
    pub fn from_maps(rig: &Rig, maps: &BevMaps) -> Result<Tables, BevError> {
        let (w, h) = (maps.width, maps.height);
        let n = w * h;
        let nc = rig.cameras.len();
        let mut entries: Vec<Vec<[f32; 2]>> = vec![Vec::new(); nc];
        let mut runs: Vec<Vec<Run>> = vec![Vec::new(); nc];
        let mut groups: Vec<BlendGroup> = Vec::new();
        let mut fills: Vec<(u32, u32, [u8; 3])> = Vec::new();
        // Per camera pair: the packed indices of the pixels both see, in each.
        type PairSamples = ((usize, usize), Vec<u32>, Vec<u32>);
        let mut pair_samples: Vec<PairSamples> = Vec::new();
        let one = u32::from(WEIGHT_ONE);
        let foot_colour = rig.vehicle.map_or([0; 3], |f| f.colour);
        let mut involved: Vec<(usize, u32)> = Vec::with_capacity(nc);
        for p in 0..n {
            involved.clear();
            for c in 0..nc {
                let q = u32::from(maps.weights_q[c][p]);
                if q > 0 {
                    let idx = entries[c].len() as u32;
                    entries[c].push(maps.maps[c][p]);
                    involved.push((c, idx));
                    if q == one {
                        match runs[c].last_mut() {
                            Some(r)
                                if (r.start + r.len) as usize == p && r.packed + r.len == idx =>
                            {
                                r.len += 1;
                            }
                            _ => runs[c].push(Run {
                                start: p as u32,
                                len: 1,
                                packed: idx,
                            }),
                        }
                    }
                }
            }
            match involved.len() {
                0 => {
                    let colour = if maps.footprint[p] {
                        foot_colour
                    } else {
                        [0; 3]
                    };
                    match fills.last_mut() {
                        Some(f) if (f.0 + f.1) as usize == p && f.2 == colour => f.1 += 1,
                        _ => fills.push((p as u32, 1, colour)),
                    }
                }
                1 => {}
                _ => {
                    let g = match groups
                        .iter()
                        .position(|g| g.cams.iter().copied().eq(involved.iter().map(|i| i.0)))
                    {
                        Some(g) => g,
                        None => {
                            groups.push(BlendGroup {
                                cams: involved.iter().map(|i| i.0).collect(),
                                off: vec![Vec::new(); involved.len()],
                                weight: vec![Vec::new(); involved.len()],
                                ..BlendGroup::default()
                            });
                            groups.len() - 1
                        }
                    };
                    let g = &mut groups[g];
                    g.out.push(p as u32);
                    for (k, &(c, idx)) in involved.iter().enumerate() {
                        g.off[k].push(idx * 3);
                        g.weight[k].push(u32::from(maps.weights_q[c][p]));
                    }
                    for i in 0..involved.len() {
                        for j in i + 1..involved.len() {
                            let key = (involved[i].0, involved[j].0);
                            let k = match pair_samples.iter().position(|s| s.0 == key) {
                                Some(k) => k,
                                None => {
                                    pair_samples.push((key, Vec::new(), Vec::new()));
                                    pair_samples.len() - 1
                                }
                            };
                            pair_samples[k].1.push(involved[i].1);
                            pair_samples[k].2.push(involved[j].1);
                        }
                    }
                }
            }
        }
        let pairs = pair_samples
            .into_iter()
            .map(|((a, b), ia, ib)| {
                let step = ia.len().div_ceil(MAX_PAIR_SAMPLES).max(1);
                Pair {
                    a,
                    b,
                    ia: ia.iter().step_by(step).copied().collect(),
                    ib: ib.iter().step_by(step).copied().collect(),
                }
            })
            .collect();
        let mut cams = Vec::with_capacity(nc);
        let mut src_sizes = Vec::with_capacity(nc);
        for (c, (mut e, r)) in entries.into_iter().zip(runs).enumerate() {
            let m = &rig.cameras[c].model;
            let (sw, sh) = (m.width() as usize, m.height() as usize);
            let rows = e.len().div_ceil(PACK_COLS).max(1);
            e.resize(rows * PACK_COLS, [f32::NAN; 2]);
            let lut = Lut::from_map(&e, PACK_COLS, rows, sw, sh).map_err(|source| {
                BevError::CameraTable {
                    camera: rig.cameras[c].name.clone(),
                    source,
                }
            })?;
            cams.push(CamTable {
                lut,
                runs: r,
                buf: vec![0u8; rows * PACK_COLS * 3 + BUF_SLACK],
            });
            src_sizes.push((sw, sh));
        }
        Ok(Tables {
            width: w,
            height: h,
            src_sizes,
            cams,
            groups,
            fills,
            pairs,
        })
    }

    /// BEV width.
    #[must_use]
    pub fn width(&self) -> usize {
        self.width
    }

    /// BEV height.
    #[must_use]
    pub fn height(&self) -> usize {
        self.height
    }

    /// The input size each camera's table expects.
    #[must_use]
    pub fn source_sizes(&self) -> &[(usize, usize)] {
        &self.src_sizes
    }

    /// Output pixels blended from two or more cameras.
    #[must_use]
    pub fn blended_pixels(&self) -> usize {
        self.groups.iter().map(|g| g.out.len()).sum()
    }

    /// Samples remapped per frame (all cameras).
    #[must_use]
    pub fn samples_per_frame(&self) -> usize {
        self.cams
            .iter()
            .map(|c| c.lut.out_width() * c.lut.out_height())
            .sum()
    }
}
