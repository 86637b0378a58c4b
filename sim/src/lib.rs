#![doc = r#"
Simulated sensors for panoptes: pure computation, no threads, no I/O, no iceoryx2.

- [`scene`]: [`PanoramaScene`], a procedural 360-degree environment whose equirectangular
  RGB8 texture is known exactly at every time (a static gridded background plus moving objects).
- [`fisheye`]: [`DualFisheyeRenderer`], an ideal equidistant dual-fisheye camera rendering that
  scene through a lookup table built once; its geometry is exposed as data ([`LensGeometry`]).
- [`events`]: [`EventSim`], an event camera with the log-intensity model (per-pixel thresholds,
  refractory period, background noise, rate control), producing [`panoptes_proto::Event`]s
  sorted by time straight into caller-provided (shared-memory) storage: [`EventSim::advance`]
  counts a window's events, [`EventSim::write_sorted`] writes them into `MaybeUninit` slots
  (or [`EventSim::write_sorted_init`] into initialised ones).

Sensor time starts at 0 for every simulator; callers map it onto their own clock.

```
use core::mem::MaybeUninit;
use panoptes_proto::Event;
use panoptes_sim::{DualFisheyeParams, DualFisheyeRenderer, EventSim, EventSimParams, PanoramaScene};

// A small panorama seen by a small dual fisheye.
let mut scene = PanoramaScene::new(42, 256, 128)?;
let params = DualFisheyeParams { width: 128, height: 64, fov_deg: 195.0 };
let renderer = DualFisheyeRenderer::new(params, &scene)?;
let mut frame = vec![0u8; renderer.frame_len()];
scene.update(33_333);
renderer.render(&scene, &mut frame)?;

// One millisecond of a 1 Mev/s event camera, decoded into uninitialised storage.
let mut sim = EventSim::new(EventSimParams { width: 64, height: 48, ..EventSimParams::default() })?;
let count = sim.advance(1_000);
let mut out = vec![MaybeUninit::<Event>::uninit(); count];
assert_eq!(sim.write_sorted(0, &mut out), count);
# Ok::<(), panoptes_sim::SimError>(())
```
"#]

pub mod events;
pub mod fisheye;
mod rng;
pub mod scene;

pub use events::{EventSim, EventSimParams};
pub use fisheye::{DualFisheyeParams, DualFisheyeRenderer, LensGeometry};
pub use scene::PanoramaScene;

/// Everything that can go wrong when building or driving a simulated sensor.
///
/// Every variant is `Copy` and carries only numbers, so the hot paths can return it cheaply.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The panorama texture must be `width x width/2` with an even width in `8..=32768`.
    #[error(
        "invalid panorama texture size {width}x{height} (need even width in 8..=32768, height = width/2)"
    )]
    InvalidTextureSize {
        /// Requested texture width in pixels.
        width: u32,
        /// Requested texture height in pixels.
        height: u32,
    },
    /// The dual-fisheye frame must be `2*height x height` with an even height in `2..=16384`.
    #[error(
        "invalid dual-fisheye frame size {width}x{height} (need width = 2*height, even height in 2..=16384)"
    )]
    InvalidFisheyeSize {
        /// Requested frame width in pixels.
        width: u32,
        /// Requested frame height in pixels.
        height: u32,
    },
    /// The fisheye field of view must be finite and within `90..=250` degrees.
    #[error("invalid fisheye field of view {fov_deg} degrees (need 90..=250)")]
    InvalidFov {
        /// Requested field of view in degrees.
        fov_deg: f64,
    },
    /// The renderer was built for another texture size than the scene it was given.
    #[error(
        "scene texture is {actual_width}x{actual_height} but the renderer was built for {expected_width}x{expected_height}"
    )]
    TextureSizeMismatch {
        /// Texture width the lookup table was built for.
        expected_width: u32,
        /// Texture height the lookup table was built for.
        expected_height: u32,
        /// Texture width of the scene passed in.
        actual_width: u32,
        /// Texture height of the scene passed in.
        actual_height: u32,
    },
    /// An output buffer does not have the length the operation needs.
    #[error("output buffer holds {actual} bytes, expected {expected}")]
    OutputSizeMismatch {
        /// Bytes needed.
        expected: usize,
        /// Bytes given.
        actual: usize,
    },
    /// A row range lies outside the frame.
    #[error("row range {start}..{end} is outside the frame of {height} rows")]
    InvalidRowRange {
        /// First row requested.
        start: u32,
        /// One past the last row requested.
        end: u32,
        /// Frame height.
        height: u32,
    },
    /// Event-camera size must be within `1..=4096` in both directions.
    #[error("invalid event sensor size {width}x{height} (need 1..=4096 each)")]
    InvalidSensorSize {
        /// Requested sensor width.
        width: u16,
        /// Requested sensor height.
        height: u16,
    },
    /// The contrast threshold must be finite and within `(0, 10]` log units, and the per-pixel
    /// spread finite and within `[0, 10]`.
    #[error(
        "invalid contrast threshold {contrast_threshold} (sigma {threshold_sigma}); need 0 < C <= 10 and 0 <= sigma <= 10"
    )]
    InvalidThreshold {
        /// Requested mean threshold (log units).
        contrast_threshold: f32,
        /// Requested per-pixel spread (log units).
        threshold_sigma: f32,
    },
    /// The background noise rate must be finite and within `0..=10000` Hz per pixel.
    #[error("invalid noise rate {noise_rate_hz} Hz per pixel (need 0..=10000)")]
    InvalidNoiseRate {
        /// Requested noise rate per pixel.
        noise_rate_hz: f32,
    },
    /// The target event rate must be within `0.1e6..=50e6` events per second.
    #[error("invalid target rate {target_rate_ev_s} ev/s (need 0.1e6..=50e6)")]
    InvalidTargetRate {
        /// Requested rate.
        target_rate_ev_s: f64,
    },
    /// The render rate must be within `1..=100000` steps per second of sensor time.
    #[error("invalid render rate {render_hz} Hz (need 1..=100000)")]
    InvalidRenderRate {
        /// Requested render rate.
        render_hz: u32,
    },
}
