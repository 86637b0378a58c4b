//! Times the BEV compositor: 4 x WxH RGB fisheye frames of the simulated rig to its BEV, one
//! thread. `cargo run --release -p panoptes-bev --example bev_speed -- [W H M_PER_PX RUNS]`.

use std::time::Instant;

use panoptes_bev::{Compositor, Tables, sim};
use panoptes_remap::{PixelFormat, SrcImage};

/// CPU time of this thread, ms (not inflated by waiting for a core on a loaded machine).
fn thread_cpu_ms() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 * 1e3 + t.tv_nsec as f64 * 1e-6
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(d);
    let (w, h) = (num(0, 1280.0) as u32, num(1, 800.0) as u32);
    let (m_per_px, runs) = (num(2, 0.01), num(3, 50.0) as usize);
    let rig = sim::sim_rig(w, h, m_per_px);
    let t0 = Instant::now();
    let tables = Tables::build(&rig, 2)?;
    let build_s = t0.elapsed().as_secs_f64();
    println!(
        "tables: {}x{}, {} blended px, {} samples per frame, built in {:.2} s",
        tables.width(),
        tables.height(),
        tables.blended_pixels(),
        tables.samples_per_frame(),
        build_s
    );
    let frames: Vec<Vec<u8>> = rig
        .cameras
        .iter()
        .zip([1.06f32, 0.93, 1.1, 0.922])
        .map(|(cam, g)| {
            let mut f = vec![0u8; w as usize * h as usize * 3];
            sim::SurroundRenderer::new(cam, 0.0)
                .render(0, g, &mut f)
                .map(|()| f)
        })
        .collect::<Result<_, _>>()?;
    for gain in [true, false] {
        let mut blend = rig.blend;
        blend.gain = gain;
        let mut bev = Compositor::new(Tables::build(&rig, 2)?, blend, 1)?;
        let mut out = vec![0u8; bev.frame_len()];
        let mut times = Vec::new();
        let mut cpu = Vec::new();
        for _ in 0..runs {
            let c = thread_cpu_ms();
            let t = Instant::now();
            bev.compose(
                |i| {
                    Ok(SrcImage::packed(
                        PixelFormat::Rgb8,
                        &frames[i],
                        w as usize,
                        h as usize,
                        w as usize * 3,
                    )?)
                },
                &mut out,
            )?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            cpu.push(thread_cpu_ms() - c);
        }
        times.sort_by(f64::total_cmp);
        cpu.sort_by(f64::total_cmp);
        println!(
            "gain balance {gain}: wall median {:.2} ms ({:.0} fps), min {:.2} ms; \
             thread CPU time median {:.2} ms ({:.0} fps on one core)",
            times[times.len() / 2],
            1e3 / times[times.len() / 2],
            times[0],
            cpu[cpu.len() / 2],
            1e3 / cpu[cpu.len() / 2]
        );
    }
    Ok(())
}
