//! The BEV of the simulated rig against the exact ground texture, in-process.

#![allow(clippy::unwrap_used, reason = "tests fail loudly")]

use panoptes_bev::{BevMaps, Compositor, Tables, metrics, sim};
use panoptes_remap::{PixelFormat, SrcImage};

/// The simulator's exposures (their geometric mean is 1).
const GAINS: [f32; 4] = [1.06, 0.93, 1.1, 0.922];

fn run(gain_balance: bool, frames: usize) -> (metrics::Quality, Vec<[f32; 3]>) {
    let (w, h) = (640u32, 400u32);
    let mut rig = sim::sim_rig(w, h, 0.025);
    rig.blend.gain = gain_balance;
    let maps = BevMaps::build(&rig, 2).unwrap();
    assert!(maps.coverage() > 0.999, "coverage {}", maps.coverage());
    let tables = Tables::from_maps(&rig, &maps).unwrap();
    let renderers: Vec<_> = rig
        .cameras
        .iter()
        .map(|c| sim::SurroundRenderer::new(c, 0.0))
        .collect();
    let mut bev = Compositor::new(tables, rig.blend, 1).unwrap();
    let mut out = vec![0u8; bev.frame_len()];
    let mut bufs = vec![vec![0u8; (w * h * 3) as usize]; 4];
    let texture = sim::GroundTexture::new();
    let mut t_us = 0;
    for f in 0..frames {
        t_us = f as i64 * 33_333;
        for (i, r) in renderers.iter().enumerate() {
            r.render(t_us, GAINS[i], &mut bufs[i]).unwrap();
        }
        bev.compose(
            |i| {
                Ok(SrcImage::packed(
                    PixelFormat::Rgb8,
                    &bufs[i],
                    w as usize,
                    h as usize,
                    w as usize * 3,
                )?)
            },
            &mut out,
        )
        .unwrap();
    }
    let truth = sim::truth_bev(&rig, &texture, t_us);
    let mask = metrics::measured_mask(&maps, 2);
    let q = metrics::measure(&out, &truth, &maps, &mask);
    let g = bev.gains().to_vec();
    eprintln!("gain balance {gain_balance}: {q:?}, gains {g:?}");
    (q, g.iter().map(|g| [g[0], g[1], g[2]]).collect())
}

#[test]
fn bev_matches_the_ground_truth() {
    let (q, gains) = run(true, 12);
    assert_eq!(q.gaps, 0, "gaps inside the covered area");
    assert!(q.psnr_db >= 30.0, "PSNR {:.2} dB", q.psnr_db);
    assert!(
        q.blocks > 100 && q.geom_mean_px < 0.3 && q.geom_max_px < 3.0,
        "{q:?}"
    );
    assert!(
        q.seam_step < 2.0 * q.interior_step + 0.5,
        "steps at the seams: {q:?}"
    );
    // The balance undoes the simulated exposures (up to their common factor).
    for (g, e) in gains.iter().zip(GAINS) {
        for &c in g {
            assert!((c * e - 1.0).abs() < 0.03, "gain {c} for exposure {e}");
        }
    }
    let (off, _) = run(false, 1);
    assert!(
        q.psnr_db > off.psnr_db + 3.0,
        "balance on {:.2} dB, off {:.2} dB",
        q.psnr_db,
        off.psnr_db
    );
}
