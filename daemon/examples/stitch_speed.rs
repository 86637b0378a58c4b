//! Dual-fisheye stitching speed: a sim-panoramic 3840x1920 frame as NV12 (the back lens at
//! 85 % brightness, so the gain pass runs) to a 3840x1920 equirectangular RGB8 panorama, with
//! the plugin's own code (`Stitcher::stitch_into`), `threads` remap threads.
//!
//! `cargo run --release -p panoptes-daemon --example stitch_speed [-- THREADS [FRAMES]]`

use std::time::Instant;

use panoptes_config::DualFisheyeConfig;
use panoptes_daemon::plugin::dual_fisheye::Stitcher;
use panoptes_daemon::publish::StreamSpec;
use panoptes_proto::{FrameHeader, Stream, pixel_format};
use panoptes_sim::{DualFisheyeParams, DualFisheyeRenderer, PanoramaScene};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let threads: u32 = args.next().map_or(Ok(2), |a| a.parse())?;
    let frames: usize = args.next().map_or(Ok(60), |a| a.parse())?;
    let (w, h) = (3840u32, 1920u32);
    let scene = PanoramaScene::new(1, 4096, 2048)?;
    let r = DualFisheyeRenderer::new(
        DualFisheyeParams {
            width: w,
            height: h,
            fov_deg: 195.0,
        },
        &scene,
    )?;
    let mut rgb = vec![0u8; r.frame_len()];
    r.render(&scene, &mut rgb)?;
    // RGB -> NV12 (BT.601 limited range), back lens darker.
    let (wu, hu) = (w as usize, h as usize);
    let mut nv12 = vec![0u8; wu * hu * 3 / 2];
    let yuv = |p: &[u8], dim: f64| {
        let (r, g, b) = (
            f64::from(p[0]) * dim,
            f64::from(p[1]) * dim,
            f64::from(p[2]) * dim,
        );
        let y = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
        let u = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
        let v = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
        [y, u, v]
    };
    for y in 0..hu {
        for x in 0..wu {
            let dim = if x >= hu { 0.85 } else { 1.0 };
            let i = (y * wu + x) * 3;
            let [yy, u, v] = yuv(&rgb[i..i + 3], dim);
            nv12[y * wu + x] = yy.round() as u8;
            if x % 2 == 0 && y % 2 == 0 {
                let c = wu * hu + (y / 2) * wu + x;
                nv12[c] = u.round() as u8;
                nv12[c + 1] = v.round() as u8;
            }
        }
    }
    let c = DualFisheyeConfig {
        threads,
        ..DualFisheyeConfig::default()
    };
    let spec = StreamSpec {
        stream: Stream::Frames,
        max_len: 0,
        width: w,
        height: h,
        pixel_format: pixel_format::NV12,
    };
    let built = Instant::now();
    let mut st = Stitcher::new(&c, &spec)?;
    let build_s = built.elapsed().as_secs_f64();
    let header = FrameHeader {
        width: w,
        height: h,
        stride: w,
        pixel_format: pixel_format::NV12,
        ..FrameHeader::default()
    };
    let mut out = vec![0u8; st.frame_len()];
    for _ in 0..5 {
        st.stitch_into(&header, &nv12, &mut out)?;
    }
    let mut times = Vec::with_capacity(frames);
    for _ in 0..frames {
        let t = Instant::now();
        st.stitch_into(&header, &nv12, &mut out)?;
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let [g0, g1] = st.gains();
    println!(
        "{{\"threads\":{threads},\"frames\":{frames},\"median_ms\":{:.2},\"min_ms\":{:.2},\"fps\":{:.1},\"overlap_px\":{},\"build_s\":{build_s:.2},\"gain_ratio\":{:.4}}}",
        median * 1e3,
        times[0] * 1e3,
        1.0 / median,
        st.overlap_pixels(),
        g1[1] / g0[1]
    );
    Ok(())
}
