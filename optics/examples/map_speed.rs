//! Times building maps: `cargo run --release -p panoptes-optics --example map_speed`.
use panoptes_optics::nalgebra::Rotation3;
use panoptes_optics::{CameraModel, Intrinsics, MapOptions, Projection, View, build_map_with};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let k = Intrinsics::new(600.0, 600.0, 959.5, 959.5);
    let kb4 = CameraModel::new(
        1920,
        1920,
        Projection::Kb4 {
            k,
            k1: 0.02,
            k2: -0.003,
            k3: 0.0,
            k4: 0.0,
            alpha: 0.0,
        },
    )?
    .with_fov_deg(195.0)?;
    let ds = CameraModel::new(
        1920,
        1920,
        Projection::DoubleSphere {
            k,
            xi: -0.2,
            alpha: 0.6,
        },
    )?;
    for (name, model) in [("kb4", &kb4), ("ds", &ds)] {
        for view in [
            "equirect:width=3840,height=1920",
            "pinhole:fx=600,width=1920,height=1080,yaw=20",
        ] {
            let view: View = view.parse()?;
            for threads in [1, 2] {
                let t = Instant::now();
                let map = build_map_with(
                    model,
                    &view,
                    &Rotation3::identity(),
                    &MapOptions {
                        threads,
                        ..Default::default()
                    },
                );
                println!(
                    "{name} -> {view}: {} threads {:.1} ms ({} valid)",
                    threads,
                    t.elapsed().as_secs_f64() * 1e3,
                    map.valid_count()
                );
            }
        }
    }
    Ok(())
}
