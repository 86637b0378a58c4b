//! The `bev` plugin inside the daemon on four `sim-surround` cameras (four sources, paired by
//! timestamp), received in another process and measured against the exact ground texture:
//! PSNR, geometric error, gaps inside the covered area, steps at the seams, gain balance.

use panoptes_bev::{BevMaps, metrics, sim};
use panoptes_tests::{Daemon, Scratch};

#[test]
fn bev_plugin_on_sim_surround() {
    let (cw, ch) = (480u32, 300u32);
    let rig = sim::sim_rig(cw, ch, 0.04);
    let scratch = Scratch::new("bev-daemon");
    let rig_path = scratch.write("rig.toml", &rig.to_toml().expect("rig toml"));
    let rig_s = rig_path.to_str().expect("utf-8 path");
    let gains = [1.06, 0.93, 1.1, 0.922];
    let mut toml = String::new();
    for (name, g) in sim::CAMERAS.iter().zip(gains) {
        toml += &format!(
            "[[source]]\nname = \"{name}\"\nkind = \"sim-surround\"\nrig = \"{rig_s}\"\n\
             camera = \"{name}\"\nfps = 10.0\ngain = {g}\n"
        );
    }
    toml += &format!(
        "[[plugin]]\nname = \"bev\"\nkind = \"bev\"\n\
         input = [\"front\", \"left\", \"rear\", \"right\"]\nrig = \"{rig_s}\"\n"
    );
    let d = Daemon::start(&toml);
    let (w, h) = (rig.grid.width() as usize, rig.grid.height() as usize);
    let (data, header) = d.last_frame("panoptes/bev/frames", 4);
    assert_eq!(
        (
            header["width"].as_u64(),
            header["height"].as_u64(),
            header["pixel_format"].as_u64(),
            header["payload_len"].as_u64()
        ),
        (
            Some(w as u64),
            Some(h as u64),
            Some(2),
            Some((w * h * 3) as u64)
        ),
        "{header}"
    );
    let t_us = header["t_us"].as_i64().expect("t_us");
    // The sources publish multiples of the 100 ms period: the set was paired exactly.
    assert_eq!(t_us % 100_000, 0, "{header}");
    let maps = BevMaps::build(&rig, 2).expect("maps");
    let truth = sim::truth_bev(&rig, &sim::GroundTexture::new(), t_us);
    let mask = metrics::measured_mask(&maps, 2);
    let q = metrics::measure(&data, &truth, &maps, &mask);
    eprintln!(
        "bev {w}x{h} from 4 x sim-surround {cw}x{ch} at t_us {t_us}: PSNR {:.2} dB over {} px, \
         geometric error mean {:.3} px, max {:.3} px ({} blocks), gaps {}, error step across \
         seams {:.3} vs {:.3} overall",
        q.psnr_db,
        q.pixels,
        q.geom_mean_px,
        q.geom_max_px,
        q.blocks,
        q.gaps,
        q.seam_step,
        q.interior_step
    );
    assert!(q.pixels > w * h / 2, "{q:?}");
    assert_eq!(q.gaps, 0, "black pixels inside the covered area: {q:?}");
    assert!(q.psnr_db >= 30.0, "PSNR {:.2} dB", q.psnr_db);
    assert!(
        q.blocks > 20 && q.geom_mean_px < 0.3 && q.geom_max_px < 3.0,
        "{q:?}"
    );
    assert!(
        q.seam_step < 2.0 * q.interior_step + 0.5,
        "steps at the seams: {q:?}"
    );
    // The footprint is painted, not sampled.
    let c = (h / 2 * w + w / 2) * 3;
    assert_eq!(&data[c..c + 3], &[40, 40, 40]);
}
