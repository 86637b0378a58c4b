//! `bev`: a surround rig's camera frames (one input per camera, paired by sensor timestamp by
//! the runtime) composed into one bird's-eye-view RGB frame by `panoptes-bev`.
//!
//! The lookup tables are built in the constructor for the inputs' declared sizes. A table
//! thread (`bev-<name>`) rebuilds them off the hot path when the rig file changes (checked
//! every 500 ms; the BEV grid size must stay the same, the output stream's size is fixed) or
//! when an input's frame size changes (the intrinsics are scaled to the new size). Until new
//! tables are ready the old ones stay in use; frames of a size no table fits yet are skipped
//! (never composed into black gaps). Old tables are handed back to the table thread to be
//! freed, so the hot path neither allocates nor frees.

use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime};

use panoptes_bev::sim::{SIM_RIG, load_rig};
use panoptes_bev::{BlendParams, Compositor, Rig, Tables};
use panoptes_config::BevConfig;
use panoptes_proto::{FrameHeader, Stream, pixel_format};
use tracing::{info, warn};

use super::lens::Formats;
use super::{BuildPlugin, Input, InputError, MAX_INPUTS, MultiPlugin, Plugin, PluginError};
use crate::publish::{Outputs, StreamSpec};

// Every camera of a rig is one input of the runtime's per-set array.
const _: () = assert!(panoptes_bev::MAX_CAMERAS <= MAX_INPUTS);

/// New tables, their input sizes and blend settings.
type Ready = (Tables, Vec<(u32, u32)>, BlendParams);

/// What the table thread and the plugin share.
#[derive(Debug, Default)]
struct Slot {
    /// Input sizes the plugin has seen and wants tables for.
    want: Vec<(u32, u32)>,
    /// New tables, ready to swap in.
    ready: Option<Ready>,
    /// Tables swapped out, for the table thread to free.
    retired: Option<Tables>,
    stop: bool,
}

#[derive(Debug)]
struct Shared {
    slot: Mutex<Slot>,
    wake: Condvar,
}

/// The `bev` plugin.
#[derive(Debug)]
pub struct BevPlugin {
    compositor: Compositor,
    formats: Vec<Formats>,
    /// Input sizes the current tables are for.
    sizes: Vec<(u32, u32)>,
    /// Sizes already requested from the table thread.
    requested: Vec<(u32, u32)>,
    out_w: u32,
    out_h: u32,
    /// `tolerance_us`: how far apart the frames of one set may be.
    tolerance_us: i64,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

fn mtime(path: &Option<PathBuf>) -> Option<SystemTime> {
    path.as_ref()
        .and_then(|p| std::fs::metadata(p).ok())
        .and_then(|m| m.modified().ok())
}

impl BevPlugin {
    /// Loads the rig and builds the tables for inputs like `inputs` (one per rig camera, in
    /// order).
    pub fn new(name: &str, c: &BevConfig, inputs: &[StreamSpec]) -> Result<Self, PluginError> {
        let started = std::time::Instant::now();
        let rig = load_rig(&c.rig, None)?;
        if inputs.len() != rig.cameras.len() {
            return Err(PluginError::input(
                "bev",
                InputError::RigInputs {
                    inputs: inputs.len(),
                    cameras: rig.cameras.len(),
                    names: rig
                        .cameras
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", "),
                },
            ));
        }
        let mut formats = Vec::new();
        for s in inputs {
            let f = Formats::of(s.pixel_format, "bev")?;
            if f.out_bpp != 3 || f.output != pixel_format::RGB8 {
                return Err(PluginError::input(
                    "bev",
                    InputError::PixelFormat {
                        found: s.pixel_format,
                        takes: "rgb8, yuyv or nv12",
                    },
                ));
            }
            formats.push(f);
        }
        let sizes: Vec<(u32, u32)> = inputs.iter().map(|s| (s.width, s.height)).collect();
        let sized = rig.with_sizes(&sizes)?;
        let threads = c.threads as usize;
        let tables = Tables::build(&sized, threads.max(2))?;
        info!(
            plugin = name,
            width = tables.width(),
            height = tables.height(),
            blended_px = tables.blended_pixels(),
            samples = tables.samples_per_frame(),
            ms = started.elapsed().as_millis() as u64,
            "bev: lookup tables built"
        );
        let (out_w, out_h) = (tables.width() as u32, tables.height() as u32);
        let compositor = Compositor::new(tables, rig.blend, threads)?;
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot {
                want: sizes.clone(),
                ..Slot::default()
            }),
            wake: Condvar::new(),
        });
        let rig_path = (c.rig != SIM_RIG).then(|| PathBuf::from(&c.rig));
        let thread = {
            let shared = Arc::clone(&shared);
            let plugin = name.to_owned();
            let built = sizes.clone();
            std::thread::Builder::new()
                .name(format!("bev-{name}"))
                .spawn(move || table_thread(&plugin, rig_path, rig, built, (out_w, out_h), &shared))
                .map_err(|e| PluginError::spawn("bev table", e))?
        };
        Ok(BevPlugin {
            compositor,
            formats,
            requested: sizes.clone(),
            sizes,
            out_w,
            out_h,
            tolerance_us: c.tolerance_us,
            shared,
            thread: Some(thread),
        })
    }

    /// Output bytes per frame.
    #[must_use]
    pub fn frame_len(&self) -> usize {
        self.compositor.frame_len()
    }

    /// The gains applied to the last frame.
    #[must_use]
    pub fn gains(&self) -> &[[f32; 3]] {
        self.compositor.gains()
    }

    /// Swaps in tables the table thread finished (no allocation, no waiting).
    fn adopt_new_tables(&mut self) {
        let Ok(mut slot) = self.shared.slot.try_lock() else {
            return;
        };
        if let Some((tables, sizes, params)) = slot.ready.take() {
            let old = self.compositor.replace_tables(tables);
            self.compositor.set_params(params);
            // Same length (one per camera): copies in place.
            self.sizes.copy_from_slice(&sizes);
            slot.retired = Some(old);
            slot.want.copy_from_slice(&self.requested);
            drop(slot);
            self.shared.wake.notify_one();
            drop(sizes);
        }
    }

    /// Composes one set of headers and payloads into `out`. Returns false when a frame's size
    /// has no table yet (the set is skipped).
    pub fn compose_into(
        &mut self,
        frames: &[Option<(&FrameHeader, &[u8])>],
        out: &mut [u8],
    ) -> Result<bool, PluginError> {
        self.adopt_new_tables();
        let mut fits = true;
        let mut changed = false;
        for (i, f) in frames.iter().enumerate() {
            let Some((h, _)) = f else {
                return Err(PluginError::input("bev", InputError::MissingInput));
            };
            if h.pixel_format != self.formats[i].input {
                return Err(PluginError::input("bev", InputError::FormatChanged));
            }
            let size = (h.width, h.height);
            if size != self.sizes[i] {
                fits = false;
            }
            if size != self.requested[i] {
                self.requested[i] = size;
                changed = true;
            }
        }
        if changed {
            if let Ok(mut slot) = self.shared.slot.lock() {
                slot.want.copy_from_slice(&self.requested);
            }
            self.shared.wake.notify_one();
        }
        if !fits {
            return Ok(false);
        }
        let formats = &self.formats;
        self.compositor.compose(
            |i| {
                let (h, data) = frames[i].ok_or(panoptes_bev::BevError::Input("missing input"))?;
                formats[i].source(h, data, h.width, h.height).map_err(|_| {
                    panoptes_bev::BevError::Input("input frame does not fit its header")
                })
            },
            out,
        )?;
        Ok(true)
    }
}

impl Drop for BevPlugin {
    fn drop(&mut self) {
        if let Ok(mut slot) = self.shared.slot.lock() {
            slot.stop = true;
        }
        self.shared.wake.notify_one();
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            warn!("bev: the table thread panicked");
        }
    }
}

/// Rebuilds the tables when the rig file or the wanted input sizes change.
fn table_thread(
    plugin: &str,
    rig_path: Option<PathBuf>,
    mut rig: Rig,
    mut built: Vec<(u32, u32)>,
    out_size: (u32, u32),
    shared: &Shared,
) {
    let mut stamp = mtime(&rig_path);
    loop {
        let want = {
            let Ok(mut slot) = shared.slot.lock() else {
                return;
            };
            slot.retired = None;
            if slot.stop {
                return;
            }
            if slot.want == built {
                slot = match shared.wake.wait_timeout(slot, Duration::from_millis(500)) {
                    Ok((s, _)) => s,
                    Err(_) => return,
                };
                slot.retired = None;
                if slot.stop {
                    return;
                }
            }
            (slot.want != built).then(|| slot.want.clone())
        };
        let now = mtime(&rig_path);
        let rig_changed = now != stamp;
        if want.is_none() && !rig_changed {
            continue;
        }
        let want = want.unwrap_or_else(|| built.clone());
        if rig_changed {
            stamp = now;
            if let Some(p) = &rig_path {
                match Rig::load(p) {
                    Ok(r) if (r.grid.width(), r.grid.height()) != out_size => warn!(
                        plugin,
                        "bev: the rig file changes the BEV size; reload the daemon to apply it"
                    ),
                    Ok(r) if r.cameras.len() != rig.cameras.len() => warn!(
                        plugin,
                        "bev: the rig file changes the camera count; reload the daemon to apply it"
                    ),
                    Ok(r) => rig = r,
                    Err(e) => {
                        warn!(plugin, error = %crate::runtime::error_chain(&e), "bev: rig file unreadable, keeping the old tables")
                    }
                }
            }
        }
        let started = std::time::Instant::now();
        let tables = rig.with_sizes(&want).and_then(|r| Tables::build(&r, 2));
        match tables {
            Ok(t) => {
                info!(
                    plugin,
                    ?want,
                    ms = started.elapsed().as_millis() as u64,
                    "bev: lookup tables rebuilt"
                );
                if let Ok(mut slot) = shared.slot.lock() {
                    slot.ready = Some((t, want.clone(), rig.blend));
                }
                built = want;
            }
            Err(e) => {
                warn!(plugin, error = %crate::runtime::error_chain(&e), "bev: cannot rebuild the tables");
                built = want;
            }
        }
    }
}

impl MultiPlugin for BevPlugin {
    fn outputs(&self) -> Vec<StreamSpec> {
        vec![StreamSpec {
            stream: Stream::Frames,
            max_len: self.frame_len() as u64,
            width: self.out_w,
            height: self.out_h,
            pixel_format: pixel_format::RGB8,
        }]
    }

    fn tolerance_us(&self) -> i64 {
        self.tolerance_us
    }

    fn process_set(
        &mut self,
        inputs: &[Option<Input<'_>>],
        out: &mut Outputs,
    ) -> Result<(), PluginError> {
        let mut frames: [Option<(&FrameHeader, &[u8])>; MAX_INPUTS] = [None; MAX_INPUTS];
        let n = inputs.len().min(MAX_INPUTS);
        for (f, i) in frames.iter_mut().zip(inputs) {
            if let Some(Input::Frame { header, data }) = i {
                *f = Some((*header, *data));
            }
        }
        let Some(Some((first, _))) = frames.first().copied() else {
            return Ok(());
        };
        let len = self.frame_len();
        let mut loan = out.frames().loan(len)?;
        {
            let hdr = loan.header_mut();
            hdr.t_us = first.t_us;
            hdr.t_end_us = first.t_end_us;
            hdr.t_host_ns = first.t_host_ns;
            hdr.arrival_ns = first.arrival_ns;
            hdr.width = self.out_w;
            hdr.height = self.out_h;
            hdr.stride = self.out_w * 3;
            hdr.pixel_format = pixel_format::RGB8;
            hdr.planes = 1;
            hdr.exposure_us = first.exposure_us;
            hdr.dropped_before = frames[..n]
                .iter()
                .flatten()
                .map(|(h, _)| h.dropped_before)
                .max()
                .unwrap_or(0);
        }
        // Dropping the loan unsent (skipped set or error) returns it.
        if self.compose_into(&frames[..n], loan.payload_mut())? {
            loan.send()?;
        }
        Ok(())
    }
}

impl BuildPlugin for BevConfig {
    fn build(&self, _name: &str, _input: &StreamSpec) -> Result<Box<dyn Plugin>, PluginError> {
        Err(PluginError::input(
            "bev",
            InputError::InputCount {
                expected: "several inputs (one per rig camera)",
                found: 1,
            },
        ))
    }

    fn build_multi(
        &self,
        name: &str,
        inputs: &[StreamSpec],
    ) -> Result<Box<dyn MultiPlugin>, PluginError> {
        Ok(Box::new(BevPlugin::new(name, self, inputs)?))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests fail loudly")]
mod tests {
    use super::*;
    use panoptes_bev::sim;

    fn frames(rig: &Rig, w: u32, h: u32) -> Vec<(FrameHeader, Vec<u8>)> {
        let sized = rig.with_sizes(&[(w, h); 4]).unwrap();
        sized
            .cameras
            .iter()
            .map(|c| {
                let mut data = vec![0u8; (w * h * 3) as usize];
                sim::SurroundRenderer::new(c, 0.0)
                    .render(0, 1.0, &mut data)
                    .unwrap();
                let header = FrameHeader {
                    width: w,
                    height: h,
                    stride: w * 3,
                    pixel_format: pixel_format::RGB8,
                    ..FrameHeader::default()
                };
                (header, data)
            })
            .collect()
    }

    fn set(f: &[(FrameHeader, Vec<u8>)]) -> Vec<Option<(&FrameHeader, &[u8])>> {
        f.iter().map(|(h, d)| Some((h, d.as_slice()))).collect()
    }

    #[test]
    fn the_config_names_the_sim_rig_as_the_bev_crate_does() {
        assert_eq!(panoptes_config::SIM_RIG, SIM_RIG);
    }

    #[test]
    fn a_resolution_change_rebuilds_the_tables_off_the_hot_path_without_gaps() {
        let dir = std::env::temp_dir().join(format!("bev-plugin-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let rig = sim::sim_rig(160, 100, 0.1);
        let path = dir.join("rig.toml");
        std::fs::write(&path, rig.to_toml().unwrap()).unwrap();
        let c = BevConfig {
            rig: path.display().to_string(),
            ..BevConfig::default()
        };
        let spec = StreamSpec {
            stream: Stream::Frames,
            max_len: 0,
            width: 160,
            height: 100,
            pixel_format: pixel_format::RGB8,
        };
        let mut p =
            BevPlugin::new("t", &c, &[spec.clone(), spec.clone(), spec.clone(), spec]).unwrap();
        let mut out = vec![0u8; p.frame_len()];
        let small = frames(&rig, 160, 100);
        assert!(p.compose_into(&set(&small), &mut out).unwrap());
        let before = out.clone();
        // The cameras switch to 320x200: skipped (not composed into black) until the table
        // thread has rebuilt the tables for the new size, then composed as before.
        let big = frames(&rig, 320, 200);
        assert!(!p.compose_into(&set(&big), &mut out).unwrap());
        let t0 = std::time::Instant::now();
        while !p.compose_into(&set(&big), &mut out).unwrap() {
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "tables never rebuilt"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
        let black = |b: &[u8]| b.chunks_exact(3).filter(|px| px == &[0, 0, 0]).count();
        assert_eq!(black(&out), black(&before));
        // The same ground, now seen at a finer source resolution: at least as close to the truth.
        let maps = panoptes_bev::BevMaps::build(&rig, 1).unwrap();
        let truth = sim::truth_bev(&rig, &sim::GroundTexture::new(), 0);
        let mask = panoptes_bev::metrics::measured_mask(&maps, 1);
        let q_small = panoptes_bev::metrics::measure(&before, &truth, &maps, &mask);
        let q_big = panoptes_bev::metrics::measure(&out, &truth, &maps, &mask);
        assert_eq!(q_big.gaps, 0);
        assert!(
            q_big.psnr_db > 25.0 && q_big.psnr_db >= q_small.psnr_db,
            "{q_small:?} {q_big:?}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
