//! `panoptes optics map`, `panoptes optics project`, `panoptes optics export` and `panoptes
//! dewarp`: camera models offline,
//! through panoptes-optics (calibration import, views, float maps) and panoptes-remap (the
//! fixed-point bilinear engine the daemon uses).
//!
//! Images: PNG (8 or 16 bit, any colour type; 16-bit is reduced to 8), baseline and progressive
//! JPEG, binary PGM/PPM (`P5`/`P6`, maxval 255) in; PNG, JPEG or PGM/PPM out by extension. Grey
//! stays grey, RGB stays RGB, RGBA (and grey + alpha) is remapped as RGBA (JPEG drops the alpha).

use std::io::Write;
use std::path::Path;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use anyhow::{Context as _, bail};
use panoptes_optics::export::ExportOptions;
use panoptes_optics::nalgebra::{Rotation3, Vector3};
use panoptes_optics::{Camera, MapOptions, View};
use panoptes_remap::{Lut, PixelFormat, RemapOptions, Remapper, SrcImage};
use serde_json::json;

use crate::image::{Image, encode_png};
use crate::{Command, OpticsCommand, SlamFormat};
use panoptes_codec::npy::NpyData;

/// Runs `optics ...` or `dewarp`; the exit code on success.
///
/// # Errors
/// Unreadable calibration, bad input arrays or images, unwritable output.
pub fn run(command: &Command, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    match command {
        Command::Optics {
            command:
                OpticsCommand::Map {
                    calib,
                    view,
                    out: path,
                    camera,
                    no_clip,
                },
        } => map(calib, view, path, camera.as_deref(), !*no_clip, json, out),
        Command::Optics {
            command:
                OpticsCommand::Project {
                    calib,
                    points,
                    out: path,
                    camera,
                },
        } => project(calib, points, path, camera.as_deref(), json, out),
        Command::Optics {
            command:
                OpticsCommand::Export {
                    calib,
                    camera,
                    format,
                    out: path,
                    view,
                    fps,
                    bgr,
                    mask,
                },
        } => {
            let opts = ExportOptions {
                cameras: camera.clone(),
                view: *view,
                fps: *fps,
                bgr: *bgr,
            };
            export(calib, *format, &opts, path, mask.as_deref(), json, out)
        }
        Command::Dewarp {
            calib,
            view,
            input,
            out: path,
            camera,
            quality,
            border,
        } => {
            let d = Dewarp {
                calib,
                view,
                input,
                output: path,
                camera: camera.as_deref(),
                quality: *quality,
                border: border.as_deref(),
            };
            d.run(json, out)
        }
        _ => bail!("not an optics command"),
    }
}

/// The camera `name` of the calibration in `path`, or its first camera.
fn load_camera(path: &Path, name: Option<&str>) -> anyhow::Result<Camera> {
    let calib = panoptes_optics::load(path)?;
    let names = || {
        calib
            .cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match name {
        Some(n) => calib
            .camera(n)
            .cloned()
            .with_context(|| format!("{}: no camera `{n}` (cameras: {})", path.display(), names())),
        None => calib
            .cameras
            .first()
            .cloned()
            .with_context(|| format!("{}: no cameras", path.display())),
    }
}

fn cam_from_ref(camera: &Camera) -> Rotation3<f64> {
    camera.t_cam_ref.rotation.to_rotation_matrix()
}

/// Progress of a map build on stderr: rows done, at most twice a second, only after a second.
struct RowProgress {
    label: &'static str,
    total: u32,
    started: Instant,
    last: Mutex<Option<Instant>>,
}

impl RowProgress {
    fn new(label: &'static str, total: u32) -> RowProgress {
        RowProgress {
            label,
            total,
            started: Instant::now(),
            last: Mutex::new(None),
        }
    }

    fn update(&self, rows: usize) {
        let now = Instant::now();
        if now.duration_since(self.started) < Duration::from_secs(1) {
            return;
        }
        let Ok(mut last) = self.last.try_lock() else {
            return;
        };
        if last.is_some_and(|t| now.duration_since(t) < Duration::from_millis(500)) {
            return;
        }
        *last = Some(now);
        let pct = 100.0 * rows as f64 / f64::from(self.total.max(1));
        eprint!(
            "\r{}: {rows}/{} rows ({pct:.0} %)   ",
            self.label, self.total
        );
    }

    fn done(&self) {
        let printed = match self.last.lock() {
            Ok(l) => l.is_some(),
            Err(p) => p.into_inner().is_some(),
        };
        if printed {
            eprintln!(
                "\r{}: {}/{} rows, done   ",
                self.label, self.total, self.total
            );
        }
    }
}

/// Builds the map of `view` for `camera` with progress on stderr; the map and the seconds taken.
fn build_map(
    camera: &Camera,
    view: &View,
    clip: bool,
) -> anyhow::Result<(panoptes_optics::Map, f64)> {
    // Guard against views whose float map would not fit in memory by a typo.
    let pixels = u64::from(view.width()) * u64::from(view.height());
    if pixels > 1 << 28 {
        bail!(
            "view {}x{} is too large ({pixels} pixels, at most 2^28)",
            view.width(),
            view.height()
        );
    }
    let progress = RowProgress::new("building map", view.height());
    let report = |rows: usize| progress.update(rows);
    let opts = MapOptions {
        threads: 0,
        clip_to_sensor: clip,
        progress: Some(&report),
    };
    let t0 = Instant::now();
    let map = panoptes_optics::build_map_with(&camera.model, view, &cam_from_ref(camera), &opts);
    let seconds = t0.elapsed().as_secs_f64();
    progress.done();
    Ok((map, seconds))
}

/// `panoptes optics export`: the settings file and, with `--mask`, the mask PNG.
fn export(
    calib_path: &Path,
    format: SlamFormat,
    opts: &ExportOptions,
    path: &Path,
    mask_path: Option<&Path>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let calib = panoptes_optics::load(calib_path)?;
    let what = || format!("{}", calib_path.display());
    let text = match format {
        SlamFormat::Orbslam3 => panoptes_optics::export::orbslam3(&calib, opts),
        SlamFormat::Stella => panoptes_optics::export::stella(&calib, opts),
    }
    .with_context(what)?;
    if mask_path.is_some() && format == SlamFormat::Orbslam3 {
        bail!("--mask: ORB-SLAM3 takes no mask image (use --format stella)");
    }
    std::fs::write(path, &text).with_context(|| format!("writing {}", path.display()))?;
    let mut mask_json = serde_json::Value::Null;
    if let Some(mask_path) = mask_path {
        let m = panoptes_optics::export::mask(&calib, opts, 0).with_context(what)?;
        let seen = m.data.iter().filter(|&&d| d != 0).count();
        let (width, height) = (m.width, m.height);
        let png = encode_png(&Image::Gray8 {
            width,
            height,
            data: m.data,
        })?;
        std::fs::write(mask_path, png)
            .with_context(|| format!("writing {}", mask_path.display()))?;
        mask_json = json!({"path": mask_path, "width": width, "height": height, "seen": seen});
    }
    let name = match format {
        SlamFormat::Orbslam3 => "orbslam3",
        SlamFormat::Stella => "stella",
    };
    if json {
        let v = json!({"calib": calib_path, "format": name, "out": path,
            "cameras": panoptes_optics::export::select(&calib, &opts.cameras)?
                .iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
            "view": opts.view.map(|v| v.to_string()), "mask": mask_json});
        writeln!(out, "{v}")?;
    } else {
        writeln!(out, "wrote {name} settings to {}", path.display())?;
        if let Some(mask_path) = mask_path {
            writeln!(out, "wrote mask to {}", mask_path.display())?;
        }
    }
    Ok(0)
}

fn map(
    calib: &Path,
    view: &View,
    path: &Path,
    camera: Option<&str>,
    clip: bool,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let cam = load_camera(calib, camera)?;
    let (map, seconds) = build_map(&cam, view, clip)?;
    let shape = [map.height as usize, map.width as usize, 2];
    let values: Vec<f32> = map.data.iter().flatten().copied().collect();
    panoptes_codec::npy::write(path, &shape, &NpyData::F32(values))
        .with_context(|| format!("writing {}", path.display()))?;
    let valid = map.valid_count();
    if json {
        let v = json!({"calib": calib, "camera": cam.name, "view": view.to_string(), "out": path,
            "shape": shape, "valid": valid, "clip": clip, "seconds": seconds});
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "wrote {}x{} map of camera {} to {} ({valid} of {} pixels map, {seconds:.3} s)",
            map.width,
            map.height,
            cam.name,
            path.display(),
            map.data.len()
        )?;
    }
    Ok(0)
}

fn project(
    calib: &Path,
    points: &Path,
    path: &Path,
    camera: Option<&str>,
    json: bool,
    out: &mut impl Write,
) -> anyhow::Result<i32> {
    let cam = load_camera(calib, camera)?;
    let (shape, values) = panoptes_codec::npy::read_f64(points)
        .with_context(|| format!("reading {}", points.display()))?;
    if shape.len() != 2 || shape[1] != 3 {
        let dims: Vec<String> = shape.iter().map(ToString::to_string).collect();
        bail!(
            "{}: expected shape (N, 3) of camera-frame points, found ({})",
            points.display(),
            dims.join(", ")
        );
    }
    let n = shape[0];
    let mut pixels = Vec::with_capacity(2 * n);
    let mut visible = 0usize;
    for p in values.chunks_exact(3) {
        match cam.model.project(&Vector3::new(p[0], p[1], p[2])) {
            Some(px) => {
                visible += 1;
                pixels.extend([px.x, px.y]);
            }
            None => pixels.extend([f64::NAN, f64::NAN]),
        }
    }
    panoptes_codec::npy::write(path, &[n, 2], &NpyData::F64(pixels))
        .with_context(|| format!("writing {}", path.display()))?;
    if json {
        let v = json!({"calib": calib, "camera": cam.name, "points": points, "out": path,
            "shape": [n, 2], "count": n, "visible": visible});
        writeln!(out, "{v}")?;
    } else {
        writeln!(
            out,
            "projected {n} points through camera {} ({visible} visible), wrote {}",
            cam.name,
            path.display()
        )?;
    }
    Ok(0)
}

/// `panoptes dewarp`'s arguments.
struct Dewarp<'a> {
    calib: &'a Path,
    view: &'a View,
    input: &'a Path,
    output: &'a Path,
    camera: Option<&'a str>,
    quality: u8,
    border: Option<&'a str>,
}

impl Dewarp<'_> {
    fn run(&self, json: bool, out: &mut impl Write) -> anyhow::Result<i32> {
        // Fail on a bad output name before any work.
        let out_kind = OutKind::of(self.output)?;
        let cam = load_camera(self.calib, self.camera)?;
        let t0 = Instant::now();
        let image = read_image(self.input)?;
        let (w, h) = image.size();
        if (w, h) != (cam.model.width(), cam.model.height()) {
            bail!(
                "{} is {w}x{h} but camera {} of {} is calibrated at {}x{}",
                self.input.display(),
                cam.name,
                self.calib.display(),
                cam.model.width(),
                cam.model.height()
            );
        }
        let (format, data): (PixelFormat, &[u8]) = match &image {
            Image::Gray8 { data, .. } => (PixelFormat::Gray8, data),
            Image::Rgb8 { data, .. } => (PixelFormat::Rgb8, data),
            Image::Rgba8 { data, .. } => (PixelFormat::Rgba8, data),
            Image::Gray16 { .. } => bail!("{}: 16-bit grey input", self.input.display()),
        };
        let border = match self.border {
            Some(b) => parse_border(b)?,
            None if format == PixelFormat::Rgba8 => [0, 0, 0, 0],
            None => [0, 0, 0, 255],
        };
        let t_read = t0.elapsed().as_secs_f64();
        let (map, map_seconds) = build_map(&cam, self.view, true)?;
        let (ow, oh) = (map.width as usize, map.height as usize);
        let lut = Lut::from_map(&map.data, ow, oh, w as usize, h as usize)
            .map_err(|e| anyhow::anyhow!("building the remap table: {e}"))?;
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, panoptes_remap::MAX_THREADS);
        let mut remapper = Remapper::new(RemapOptions {
            threads,
            border,
            ..RemapOptions::default()
        })
        .map_err(|e| anyhow::anyhow!("{e}"))?;
        let bpp = format.output_bytes_per_pixel();
        let src = SrcImage::packed(format, data, w as usize, h as usize, w as usize * bpp)
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.input.display()))?;
        let mut pixels = vec![0u8; ow * oh * bpp];
        let t1 = Instant::now();
        remapper
            .remap(&lut, &src, &mut pixels, ow * bpp)
            .map_err(|e| anyhow::anyhow!("remapping: {e}"))?;
        let remap_seconds = t1.elapsed().as_secs_f64();
        let (width, height) = (map.width, map.height);
        let result = match format {
            PixelFormat::Gray8 => Image::Gray8 {
                width,
                height,
                data: pixels,
            },
            PixelFormat::Rgba8 => Image::Rgba8 {
                width,
                height,
                data: pixels,
            },
            _ => Image::Rgb8 {
                width,
                height,
                data: pixels,
            },
        };
        let bytes = out_kind
            .encode(&result, self.quality)
            .with_context(|| format!("encoding {}", self.output.display()))?;
        std::fs::write(self.output, bytes)
            .with_context(|| format!("writing {}", self.output.display()))?;
        if json {
            let v = json!({"calib": self.calib, "camera": cam.name, "view": self.view.to_string(),
                "in": self.input, "out": self.output, "width": width, "height": height,
                "channels": bpp, "valid": map.valid_count(), "read_seconds": t_read,
                "map_seconds": map_seconds, "remap_seconds": remap_seconds});
            writeln!(out, "{v}")?;
        } else {
            writeln!(
                out,
                "wrote {width}x{height} view of {} to {} (map {map_seconds:.3} s, remap {remap_seconds:.3} s)",
                self.input.display(),
                self.output.display()
            )?;
        }
        Ok(0)
    }
}

fn parse_border(s: &str) -> anyhow::Result<[u8; 4]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if !(3..=4).contains(&parts.len()) {
        bail!("--border: expected R,G,B or R,G,B,A, found `{s}`");
    }
    let mut c = [0, 0, 0, 255];
    for (i, p) in parts.iter().enumerate() {
        c[i] = p
            .parse::<u8>()
            .with_context(|| format!("--border: `{p}` is not a number in 0..=255"))?;
    }
    Ok(c)
}

/// Output image formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OutKind {
    Png,
    Jpeg,
    Pnm,
}

impl OutKind {
    fn of(path: &Path) -> anyhow::Result<OutKind> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        Ok(match ext.as_deref() {
            Some("png") => OutKind::Png,
            Some("jpg" | "jpeg") => OutKind::Jpeg,
            Some("ppm" | "pgm" | "pnm") => OutKind::Pnm,
            _ => bail!(
                "{}: unknown output format (expected .png, .jpg, .jpeg, .ppm or .pgm)",
                path.display()
            ),
        })
    }

    fn encode(self, image: &Image, quality: u8) -> anyhow::Result<Vec<u8>> {
        match self {
            OutKind::Png => encode_png(image),
            OutKind::Jpeg => encode_jpeg(image, quality),
            OutKind::Pnm => encode_pnm(image),
        }
    }
}

fn encode_jpeg(image: &Image, quality: u8) -> anyhow::Result<Vec<u8>> {
    let (w, h) = image.size();
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        bail!("{w}x{h} is too large for JPEG (at most 65535 per side)");
    };
    let (data, color) = match image {
        Image::Gray8 { data, .. } => (data, jpeg_encoder::ColorType::Luma),
        Image::Rgb8 { data, .. } => (data, jpeg_encoder::ColorType::Rgb),
        Image::Rgba8 { data, .. } => (data, jpeg_encoder::ColorType::Rgba),
        Image::Gray16 { .. } => bail!("16-bit images cannot be written as JPEG"),
    };
    let mut bytes = Vec::new();
    jpeg_encoder::Encoder::new(&mut bytes, quality).encode(data, w16, h16, color)?;
    Ok(bytes)
}

/// Binary PGM (grey) or PPM (RGB; RGBA drops the alpha).
fn encode_pnm(image: &Image) -> anyhow::Result<Vec<u8>> {
    let (w, h) = image.size();
    let (magic, data): (&str, Vec<u8>) = match image {
        Image::Gray8 { data, .. } => ("P5", data.clone()),
        Image::Rgb8 { data, .. } => ("P6", data.clone()),
        Image::Rgba8 { data, .. } => (
            "P6",
            data.chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
        ),
        Image::Gray16 { .. } => bail!("16-bit images are not written as PNM"),
    };
    let mut bytes = format!("{magic}\n{w} {h}\n255\n").into_bytes();
    bytes.extend_from_slice(&data);
    Ok(bytes)
}

/// Reads a PNG, JPEG, PGM or PPM file (by content) as 8-bit grey, RGB or RGBA.
pub(crate) fn read_image(path: &Path) -> anyhow::Result<Image> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let what = || format!("{}", path.display());
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        decode_png(&bytes).with_context(|| format!("{}: decoding PNG", what()))
    } else if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        decode_jpeg(&bytes).with_context(|| format!("{}: decoding JPEG", what()))
    } else if bytes.starts_with(b"P5") || bytes.starts_with(b"P6") {
        decode_pnm(&bytes).with_context(|| format!("{}: decoding PNM", what()))
    } else {
        bail!("{}: not a PNG, JPEG, PGM or PPM image", what())
    }
}

fn decode_png(bytes: &[u8]) -> anyhow::Result<Image> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    buf.truncate(info.buffer_size());
    let (width, height) = (info.width, info.height);
    if info.bit_depth != png::BitDepth::Eight {
        bail!("unsupported bit depth {:?} after expansion", info.bit_depth);
    }
    let line = info.line_size;
    let channels = match info.color_type {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => bail!("palette image was not expanded"),
    };
    let row = width as usize * channels;
    let packed: Vec<u8> = if line == row {
        buf
    } else {
        buf.chunks(line).flat_map(|r| r[..row].to_vec()).collect()
    };
    Ok(match channels {
        1 => Image::Gray8 {
            width,
            height,
            data: packed,
        },
        2 => Image::Rgba8 {
            width,
            height,
            data: packed
                .chunks_exact(2)
                .flat_map(|p| [p[0], p[0], p[0], p[1]])
                .collect(),
        },
        3 => Image::Rgb8 {
            width,
            height,
            data: packed,
        },
        _ => Image::Rgba8 {
            width,
            height,
            data: packed,
        },
    })
}

fn decode_jpeg(bytes: &[u8]) -> anyhow::Result<Image> {
    use zune_jpeg::zune_core::bytestream::ZCursor;
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let mut probe = zune_jpeg::JpegDecoder::new(ZCursor::new(bytes));
    probe
        .decode_headers()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let grey = probe.input_colorspace() == Some(ColorSpace::Luma);
    let out = if grey {
        ColorSpace::Luma
    } else {
        ColorSpace::RGB
    };
    let options = DecoderOptions::default().jpeg_set_out_colorspace(out);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let data = decoder.decode().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let info = decoder.info().context("no image information")?;
    let (width, height) = (u32::from(info.width), u32::from(info.height));
    let channels = if decoder.output_colorspace() == Some(ColorSpace::Luma) {
        1
    } else {
        3
    };
    if data.len() != width as usize * height as usize * channels {
        bail!(
            "decoder returned {} bytes for {width}x{height}x{channels}",
            data.len()
        );
    }
    Ok(if channels == 1 {
        Image::Gray8 {
            width,
            height,
            data,
        }
    } else {
        Image::Rgb8 {
            width,
            height,
            data,
        }
    })
}

/// Binary PGM / PPM with maxval 255 (comments allowed in the header).
fn decode_pnm(bytes: &[u8]) -> anyhow::Result<Image> {
    let mut pos = 2;
    let mut fields = [0u32; 3];
    for field in &mut fields {
        // Whitespace and comments.
        loop {
            match bytes.get(pos) {
                Some(c) if c.is_ascii_whitespace() => pos += 1,
                Some(b'#') => {
                    while bytes.get(pos).is_some_and(|&c| c != b'\n') {
                        pos += 1;
                    }
                }
                _ => break,
            }
        }
        let start = pos;
        while bytes.get(pos).is_some_and(u8::is_ascii_digit) {
            pos += 1;
        }
        let text = std::str::from_utf8(&bytes[start..pos]).unwrap_or("");
        *field = text.parse().context("bad header number")?;
    }
    // One whitespace byte separates the header from the data.
    pos += 1;
    let [width, height, maxval] = fields;
    if maxval != 255 {
        bail!("maxval {maxval}: only 8-bit (255) images are supported");
    }
    let channels = if bytes.starts_with(b"P5") { 1 } else { 3 };
    let n = width as usize * height as usize * channels;
    let data = bytes
        .get(pos..pos + n)
        .with_context(|| format!("truncated: {width}x{height}x{channels} needs {n} bytes"))?
        .to_vec();
    Ok(if channels == 1 {
        Image::Gray8 {
            width,
            height,
            data,
        }
    } else {
        Image::Rgb8 {
            width,
            height,
            data,
        }
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn image_codecs_round_trip() {
        let (width, height) = (7u32, 5u32);
        let rgb: Vec<u8> = (0..width * height * 3)
            .map(|i| (i * 7 % 256) as u8)
            .collect();
        let img = Image::Rgb8 {
            width,
            height,
            data: rgb,
        };
        let png = OutKind::Png.encode(&img, 90).unwrap();
        assert_eq!(decode_png(&png).unwrap(), img);
        let pnm = OutKind::Pnm.encode(&img, 90).unwrap();
        assert_eq!(decode_pnm(&pnm).unwrap(), img);
        let grey = Image::Gray8 {
            width,
            height,
            data: vec![100; 35],
        };
        let jpg = OutKind::Jpeg.encode(&grey, 95).unwrap();
        let back = decode_jpeg(&jpg).unwrap();
        assert_eq!(back.size(), (width, height));
        let Image::Gray8 { data, .. } = back else {
            panic!("grey JPEG decoded as {back:?}")
        };
        assert!(data.iter().all(|&v| v.abs_diff(100) <= 2), "{data:?}");
        let jpg = OutKind::Jpeg.encode(&img, 90).unwrap();
        assert!(matches!(decode_jpeg(&jpg).unwrap(), Image::Rgb8 { .. }));
        let with_comment = b"P5\n# made here\n2 1\n255\n\x01\x02";
        assert_eq!(
            decode_pnm(with_comment).unwrap(),
            Image::Gray8 {
                width: 2,
                height: 1,
                data: vec![1, 2]
            }
        );
        assert!(decode_pnm(b"P5 2 1 255\n\x01").is_err());
        assert!(OutKind::of(Path::new("a.bmp")).is_err());
    }

    #[test]
    fn borders() {
        assert_eq!(parse_border("1,2,3").unwrap(), [1, 2, 3, 255]);
        assert_eq!(parse_border("1, 2, 3, 4").unwrap(), [1, 2, 3, 4]);
        assert!(parse_border("1,2").is_err());
        assert!(parse_border("1,2,300").is_err());
    }
}
