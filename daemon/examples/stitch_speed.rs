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
    // A hash of the first frame and of the 5th (gains from the previous frames' overlap), to
    // compare kernels: every kernel choice gives the same bytes.
    let mut hash = Vec::new();
    for k in 0..5 {
        st.stitch_into(&header, &nv12, &mut out)?;
        if k == 0 || k == 4 {
            hash.push(fnv1a(&out));
        }
    }
    let mut times = Vec::with_capacity(frames);
    let cpu0 = cpu_ns();
    for _ in 0..frames {
        let t = Instant::now();
        st.stitch_into(&header, &nv12, &mut out)?;
        times.push(t.elapsed().as_secs_f64());
    }
    // CPU time of all threads over the timed frames (0 where /proc is missing).
    let cpu_ms = (cpu_ns().saturating_sub(cpu0)) as f64 / 1e6 / frames as f64;
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let [g0, g1] = st.gains();
    println!(
        "{{\"threads\":{threads},\"frames\":{frames},\"median_ms\":{:.2},\"min_ms\":{:.2},\"fps\":{:.1},\"overlap_px\":{},\"build_s\":{build_s:.2},\"gain_ratio\":{:.4},\"cpu_ms_per_frame\":{cpu_ms:.2},\"out_hash\":\"{:016x}-{:016x}\"}}",
        median * 1e3,
        times[0] * 1e3,
        1.0 / median,
        st.overlap_pixels(),
        g1[1] / g0[1],
        hash[0],
        hash[1]
    );
    Ok(())
}

/// Nanoseconds run so far by every thread of this process (`/proc/self/task/*/schedstat`,
/// first field), 0 where that is not available.
fn cpu_ns() -> u64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0;
    };
    tasks
        .flatten()
        .filter_map(|t| std::fs::read_to_string(t.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<u64>().ok())
        .sum()
}

/// 64-bit FNV-1a of `b`.
fn fnv1a(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf2_9ce4_8422_2325, |h, &x| {
        (h ^ u64::from(x)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}
