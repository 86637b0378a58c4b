//! `panoptes bev`: bird's-eye views offline, through `panoptes-bev` (the code of the daemon's
//! `bev` plugin).
//!
//! * `panoptes bev --rig FILE --in A,B,C,D --out BEV.png`: one BEV from one image per rig
//!   camera (PNG/JPEG/PPM, in the rig's camera order, RGB or grey).
//! * `panoptes bev --rig FILE --map-out DIR`: per camera `<name>_map.npy` (float32 (H, W, 2):
//!   source pixel x, y; NaN where the camera is unused) and `<name>_weight.npy` (float32
//!   (H, W), summing to 1 over the cameras where any sees the ground, 0 elsewhere).
//! * `panoptes bev calibrate --rig FILE --points P.csv --out RIG.toml`: camera poses from
//!   ground-point correspondences (`camera,u_px,v_px,x_m,y_m` lines).
//! * `panoptes bev simulate --rig FILE --out-dir DIR [--t-us T]`: the `sim-surround` cameras'
//!   images (`<name>.png`) and the exact BEV (`truth.png`) at sensor time T.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, bail};
use panoptes_bev::calibrate::{self, Correspondence};
use panoptes_bev::{BevMaps, Compositor, Rig, Tables, sim};
use panoptes_remap::{PixelFormat, SrcImage};
use serde_json::json;

use crate::image::{Image, write_png};
use crate::{BevArgs, BevCommand};
use panoptes_codec::npy::NpyData;

fn load_rig(path: &Path) -> anyhow::Result<Rig> {
    Ok(Rig::load(path)?)
}

fn threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, 16)
}

/// Runs `panoptes bev ...`; the exit code on success.
///
/// # Errors
/// Unreadable rig, images or correspondences, unwritable outputs.
pub fn run(args: &BevArgs, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    match &args.command {
        Some(BevCommand::Calibrate {
            rig,
            points,
            out: path,
            prior,
        }) => calibrate_cmd(rig, points, path, *prior, json, out),
        Some(BevCommand::Simulate {
            rig,
            out_dir,
            t_us,
            gains,
        }) => simulate(rig, out_dir, *t_us, gains, json, out),
        None => {
            let Some(rig_path) = &args.rig else {
                bail!("--rig FILE is required");
            };
            let rig = load_rig(rig_path)?;
            match (&args.map_out, args.inputs.is_empty(), &args.out) {
                (Some(dir), true, None) => map_out(&rig, dir, json, out),
                (None, false, Some(path)) => {
                    compose(&rig, &args.inputs, path, args.no_gain, json, out)
                }
                _ => bail!("give either --in A,B,.. --out BEV.png or --map-out DIR"),
            }
        }
    }
}

fn map_out(rig: &Rig, dir: &Path, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    let t0 = Instant::now();
    let maps = BevMaps::build(rig, threads())?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (w, h) = (maps.width, maps.height);
    for (i, cam) in rig.cameras.iter().enumerate() {
        let flat: Vec<f32> = maps.maps[i].iter().flat_map(|p| [p[0], p[1]]).collect();
        let map_path = dir.join(format!("{}_map.npy", cam.name));
        panoptes_codec::npy::write(&map_path, &[h, w, 2], &NpyData::F32(flat))
            .with_context(|| format!("writing {}", map_path.display()))?;
        let weight_path = dir.join(format!("{}_weight.npy", cam.name));
        panoptes_codec::npy::write(
            &weight_path,
            &[h, w],
            &NpyData::F32(maps.weights[i].clone()),
        )
        .with_context(|| format!("writing {}", weight_path.display()))?;
    }
    let coverage = maps.coverage();
    if json {
        let v = json!({
            "dir": dir, "width": w, "height": h,
            "cameras": rig.cameras.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
            "coverage": coverage, "seconds": t0.elapsed().as_secs_f64(),
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "{}: {} cameras, {w}x{h}, {:.2}% of the ground covered",
            dir.display(),
            rig.cameras.len(),
            coverage * 100.0
        )?;
    }
    Ok(0)
}

fn compose(
    rig: &Rig,
    inputs: &[PathBuf],
    path: &Path,
    no_gain: bool,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    if inputs.len() != rig.cameras.len() {
        bail!(
            "{} images for {} cameras ({}): give one per camera, in the rig's order",
            inputs.len(),
            rig.cameras.len(),
            rig.cameras
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let mut images = Vec::new();
    let mut sizes = Vec::new();
    for p in inputs {
        let img = crate::optics::read_image(p)?;
        let (w, h) = img.size();
        let rgb = match img {
            Image::Rgb8 { data, .. } => data,
            Image::Gray8 { data, .. } => data.iter().flat_map(|&v| [v, v, v]).collect(),
            Image::Rgba8 { data, .. } => data
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            Image::Gray16 { .. } => bail!("{}: 16-bit grey input", p.display()),
        };
        images.push(rgb);
        sizes.push((w, h));
    }
    let mut rig = rig.with_sizes(&sizes)?;
    if no_gain {
        rig.blend.gain = false;
    }
    let t0 = Instant::now();
    let tables = Tables::build(&rig, threads())?;
    let table_s = t0.elapsed().as_secs_f64();
    let (bw, bh) = (tables.width(), tables.height());
    let mut bev = Compositor::new(tables, rig.blend, 1)?;
    let mut pixels = vec![0u8; bev.frame_len()];
    let t1 = Instant::now();
    bev.compose(
        |i| {
            let (w, h) = (sizes[i].0 as usize, sizes[i].1 as usize);
            Ok(SrcImage::packed(
                PixelFormat::Rgb8,
                &images[i],
                w,
                h,
                w * 3,
            )?)
        },
        &mut pixels,
    )?;
    let compose_s = t1.elapsed().as_secs_f64();
    write_png(
        path,
        &Image::Rgb8 {
            width: bw as u32,
            height: bh as u32,
            data: pixels,
        },
    )?;
    let gains: Vec<Vec<f32>> = bev.gains().iter().map(|g| g.to_vec()).collect();
    if json {
        let v = json!({
            "out": path, "width": bw, "height": bh, "gains": gains,
            "table_seconds": table_s, "compose_seconds": compose_s,
        });
        writeln!(out, "{v}")?;
    } else {
        writeln!(out, "{}: {bw}x{bh} BEV, gains {gains:?}", path.display())?;
    }
    Ok(0)
}

fn calibrate_cmd(
    rig_path: &Path,
    points: &Path,
    path: &Path,
    prior: bool,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let mut rig = load_rig(rig_path)?;
    let text =
        std::fs::read_to_string(points).with_context(|| format!("reading {}", points.display()))?;
    let pts = calibrate::parse_csv(&text, &points.display().to_string())?;
    for (name, _) in &pts {
        if rig.camera(name).is_none() {
            bail!("{}: camera {name:?} is not in the rig", points.display());
        }
    }
    for cam in &mut rig.cameras {
        let mine: Vec<Correspondence> = pts
            .iter()
            .filter(|(n, _)| *n == cam.name)
            .map(|(_, c)| *c)
            .collect();
        if mine.is_empty() {
            if !cam.pose_given {
                bail!("camera {} has neither a pose nor correspondences", cam.name);
            }
            continue;
        }
        let prior_pose = (prior && cam.pose_given).then_some(cam.pose);
        let est = calibrate::estimate_pose(&cam.model, &mine, rig.ground_z_m, prior_pose.as_ref())
            .with_context(|| format!("camera {}", cam.name))?;
        cam.pose = est.pose;
        cam.pose_given = true;
        let (t, yaw, pitch, roll) = est.pose.to_ypr();
        if json {
            let v = json!({
                "camera": cam.name, "points": est.points, "rms_px": est.rms_px, "max_px": est.max_px,
                "translation_m": t, "yaw_deg": yaw, "pitch_deg": pitch, "roll_deg": roll,
            });
            writeln!(out, "{v}")?;
        } else {
            writeln!(
                out,
                "{}: {} points, rms {:.3} px (max {:.3}), t = [{:.4}, {:.4}, {:.4}] m, yaw {:.3} pitch {:.3} roll {:.3} deg",
                cam.name, est.points, est.rms_px, est.max_px, t[0], t[1], t[2], yaw, pitch, roll
            )?;
        }
    }
    let text = rig.to_toml()?;
    std::fs::write(path, format!("# written by panoptes bev calibrate\n{text}"))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(0)
}

fn simulate(
    rig_path: &Path,
    dir: &Path,
    t_us: i64,
    gains: &[f32],
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let rig = load_rig(rig_path)?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files = Vec::new();
    for (i, cam) in rig.cameras.iter().enumerate() {
        let r = sim::SurroundRenderer::new(cam, rig.ground_z_m);
        let (w, h) = (r.width(), r.height());
        let mut data = vec![0u8; w as usize * h as usize * 3];
        r.render(t_us, gains.get(i).copied().unwrap_or(1.0), &mut data)?;
        let p = dir.join(format!("{}.png", cam.name));
        write_png(
            &p,
            &Image::Rgb8 {
                width: w,
                height: h,
                data,
            },
        )?;
        files.push(p);
    }
    let truth = sim::truth_bev(&rig, &sim::GroundTexture::new(), t_us);
    let data: Vec<u8> = truth
        .iter()
        .flat_map(|p| p.map(|v| (v + 0.5).clamp(0.0, 255.0) as u8))
        .collect();
    let p = dir.join("truth.png");
    write_png(
        &p,
        &Image::Rgb8 {
            width: rig.grid.width(),
            height: rig.grid.height(),
            data,
        },
    )?;
    files.push(p);
    if json {
        writeln!(out, "{}", json!({ "files": files, "t_us": t_us }))?;
    } else {
        for f in &files {
            writeln!(out, "{}", f.display())?;
        }
    }
    Ok(0)
}
