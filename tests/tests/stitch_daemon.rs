//! The fisheye plugins inside the daemon on `sim-panoramic`, received in another process: the
//! dual-fisheye panorama against the simulator's ground-truth texture for the frame's time
//! (PSNR away from and across the seam), from one side-by-side source and from two sources of
//! one lens each, and dewarp / equirect outputs of the right size.

use panoptes_sim::PanoramaScene;
use panoptes_tests::Daemon;

const SEED: u64 = 1;
const FOV_DEG: f64 = 195.0;

/// The texture width `sim-panoramic` picks for a lens height (daemon/src/source/sim_panoramic.rs).
fn texture_width(height: u32) -> u32 {
    let f = f64::from(height) / 2.0 / (FOV_DEG.to_radians() / 2.0);
    ((f * std::f64::consts::TAU).ceil() as u32)
        .next_power_of_two()
        .clamp(512, 8192)
}

/// PSNR over the pixels `keep` selects (by output pixel index).
fn psnr(a: &[u8], b: &[u8], keep: impl Fn(usize) -> bool) -> (f64, usize) {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (p, (x, y)) in a.chunks_exact(3).zip(b.chunks_exact(3)).enumerate() {
        if keep(p) {
            for c in 0..3 {
                let d = f64::from(x[c]) - f64::from(y[c]);
                se += d * d;
            }
            n += 1;
        }
    }
    let mse = se / (3 * n.max(1)) as f64;
    (10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10(), n)
}

/// Angle in degrees between the direction of equirect pixel `p` (of `w x h`) and the front
/// lens's axis (world +x, the panorama's centre).
fn angle_from_front(p: usize, w: usize, h: usize) -> f64 {
    let (u, v) = ((p % w) as f64, (p / w) as f64);
    let lon = ((u + 0.5) / w as f64 * 2.0 - 1.0) * std::f64::consts::PI;
    let lat = (0.5 - (v + 0.5) / h as f64) * std::f64::consts::PI;
    (lat.cos() * lon.cos()).clamp(-1.0, 1.0).acos().to_degrees()
}

/// PSNR away from and across the seam of both images box-filtered by 4x4.
fn psnr_box4(a: &[u8], b: &[u8], w: usize, h: usize, half_overlap: f64) -> (f64, f64) {
    let (w4, h4) = (w / 4, h / 4);
    let box4 = |img: &[u8]| {
        let mut out = vec![0u8; w4 * h4 * 3];
        for y in 0..h4 {
            for x in 0..w4 {
                for c in 0..3 {
                    let mut s = 0u32;
                    for k in 0..16 {
                        s += u32::from(img[((4 * y + k / 4) * w + 4 * x + k % 4) * 3 + c]);
                    }
                    out[(y * w4 + x) * 3 + c] = ((s + 8) / 16) as u8;
                }
            }
        }
        out
    };
    let (a4, b4) = (box4(a), box4(b));
    let seam = |p: usize| {
        // A block is in the seam band when its centre is.
        let (x, y) = (p % w4, p / w4);
        (angle_from_front((4 * y + 2) * w + 4 * x + 2, w, h) - 90.0).abs() < half_overlap
    };
    (psnr(&a4, &b4, |p| !seam(p)).0, psnr(&a4, &b4, seam).0)
}

/// The stitched panorama of sim-panoramic `2h x h` at `w x w/2` against the truth.
fn check_stitch(d: &Daemon, name: &str, lens_h: u32) -> (f64, f64) {
    let w = texture_width(lens_h) as usize;
    let h = w / 2;
    let (data, header) = d.last_frame(&format!("panoptes/{name}/frames"), 3);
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
    let scene = PanoramaScene::new(SEED, w as u32, h as u32).expect("scene");
    let truth = scene.truth_texture_at(t_us);
    // The lenses overlap where a direction is within fov/2 of both axes: 90 +- 7.5 degrees.
    let half_overlap = FOV_DEG / 2.0 - 90.0;
    let seam = |p: usize| (angle_from_front(p, w, h) - 90.0).abs() < half_overlap;
    let (away, n_away) = psnr(&data, &truth, |p| !seam(p));
    let (across, n_seam) = psnr(&data, &truth, seam);
    // The same at a quarter of the resolution (4x4 box filter of both): sub-texel edge
    // positions, which nearest-sampled lenses cannot keep, average out.
    let (away4, across4) = psnr_box4(&data, &truth, w, h, half_overlap);
    eprintln!("{name}: 4x4-box-filtered: away {away4:.2} dB, across {across4:.2} dB");
    eprintln!(
        "{name}: sim-panoramic {}x{lens_h} -> {w}x{h} at t_us {t_us}: PSNR away from the seam \
         {away:.2} dB ({n_away} px), across the seam {across:.2} dB ({n_seam} px)",
        2 * lens_h
    );
    (away, across)
}

#[test]
fn fisheye_plugins_on_sim_panoramic() {
    // Lens height 554: the scene texture is 1024x512 and the fisheye has about one pixel per
    // texel at the lens centre; lens height 1024: texture 2048x1024, 0.92 pixels per texel.
    let mut toml = String::new();
    for (name, h) in [("pano", 554u32), ("pano-big", 1024)] {
        toml += &format!(
            "[[source]]\nname = \"{name}\"\nkind = \"sim-panoramic\"\nwidth = {}\nheight = {h}\n\
             fps = 4.0\nfov_deg = {FOV_DEG}\nseed = {SEED}\npattern = \"scene\"\n\
             [[plugin]]\nname = \"{name}-360\"\nkind = \"dual-fisheye\"\ninput = \"{name}\"\n\
             calib = \"sim\"\nfov_deg = {FOV_DEG}\nwidth = {tw}\nheight = {th}\n",
            2 * h,
            tw = texture_width(h),
            th = texture_width(h) / 2,
        );
    }
    toml += "[[plugin]]\nname = \"views\"\nkind = \"dewarp\"\ninput = \"pano\"\ncamera = \"back\"\n\
             views = [{ yaw = 180.0, fov = 100.0, width = 320, height = 240 }, \
             \"pinhole:fx=200,width=320,height=240,yaw=150,pitch=20\", \
             { yaw = -150.0, pitch = -30.0, roll = 10.0, fov = 80.0, width = 320, height = 240 }]\n\
             [[plugin]]\nname = \"front\"\nkind = \"equirect\"\ninput = \"pano\"\n\
             width = 512\nheight = 256\nyaw = 30.0\n";
    // The same lenses as two cameras of their own (one square frame each), paired by time.
    toml += &format!(
        "[[source]]\nname = \"cam-front\"\nkind = \"sim-panoramic\"\nlens = \"front\"\n\
         width = 554\nheight = 554\nfps = 4.0\nfov_deg = {FOV_DEG}\nseed = {SEED}\n\
         [[source]]\nname = \"cam-back\"\nkind = \"sim-panoramic\"\nlens = \"back\"\n\
         width = 554\nheight = 554\nfps = 4.0\nfov_deg = {FOV_DEG}\nseed = {SEED}\n\
         [[plugin]]\nname = \"pair-360\"\nkind = \"dual-fisheye\"\n\
         input = [\"cam-front\", \"cam-back\"]\ncalib = \"sim\"\nfov_deg = {FOV_DEG}\n\
         width = {tw}\nheight = {th}\n",
        tw = texture_width(554),
        th = texture_width(554) / 2,
    );
    let d = Daemon::start(&toml);

    // The scene is band-limited (edges softened over 2 texels) and point-sampled by the
    // simulated lenses, so what is left is the stitcher's bilinear interpolation at about one
    // fisheye pixel per texel (0.92 for the big one). Goal: 35 dB away from the seam. Across
    // the seam (90 +- 7.5 degrees from the lens axes) both lenses are blended; each is sampled
    // there near its image circle, where the tangential resolution is highest but the radial
    // one the same, and within a pixel of the circle the bilinear neighbourhood reaches the
    // black outside (weighted down by the feathering, which is 0 at a lens's edge). Measured
    // (2026-12-13): away / across 38.6 / 37.8 dB (1108x554), 40.5 / 40.8 dB (2048x1024), the
    // two-source pair as the side-by-side frame; across is asserted >= 33 dB, 2 dB below the
    // away goal for that edge effect.
    for (name, h) in [("pano-360", 554), ("pano-big-360", 1024), ("pair-360", 554)] {
        let (away, across) = check_stitch(&d, name, h);
        assert!(away >= 35.0, "{name}: PSNR away from the seam {away:.2} dB");
        assert!(
            across >= 33.0,
            "{name}: PSNR across the seam {across:.2} dB"
        );
    }

    // Dewarp: three views, three planes of 320x240 RGB8 in one frame.
    let (data, header) = d.last_frame("panoptes/views/frames", 2);
    assert_eq!(
        (
            header["width"].as_u64(),
            header["height"].as_u64(),
            header["planes"].as_u64(),
            header["payload_len"].as_u64()
        ),
        (Some(320), Some(240), Some(3), Some(3 * 320 * 240 * 3)),
        "{header}"
    );
    // Each view looks into the back lens: no plane is mostly border.
    for plane in data.chunks_exact(320 * 240 * 3) {
        let black = plane.chunks_exact(3).filter(|p| p == &[0, 0, 0]).count();
        assert!(black < 320 * 240 / 10, "{black} black pixels");
    }

    // Equirect of the front lens: 512x256, one plane, black behind the lens.
    let (data, header) = d.last_frame("panoptes/front/frames", 2);
    assert_eq!(
        (
            header["width"].as_u64(),
            header["height"].as_u64(),
            header["planes"].as_u64(),
            header["payload_len"].as_u64()
        ),
        (Some(512), Some(256), Some(1), Some(512 * 256 * 3)),
        "{header}"
    );
    // yaw = 30: the panorama's centre looks 30 degrees right; its left edge (lon -180, i.e.
    // world lon -150) is behind the front lens.
    let i = (128 * 512 + 2) * 3;
    assert_eq!(&data[i..i + 3], &[0, 0, 0]);
    let i = (128 * 512 + 256) * 3;
    assert_ne!(&data[i..i + 3], &[0, 0, 0]);
}
