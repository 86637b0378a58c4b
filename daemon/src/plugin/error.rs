//! Why a plugin cannot be built or cannot process a sample: typed, with the library error as
//! the source, so `{:#}` (anyhow) shows every cause.

use panoptes_proto::pixel_format;

use crate::publish::PublishError;

/// A plugin failed.
///
/// From [`Plugin::process`](super::Plugin::process) every variant but [`Publish`](Self::Publish)
/// concerns one odd input sample: the runtime counts and logs it and carries on. At build time
/// any of them stops the plugin from starting, and the runtime reports it.
#[derive(Debug, thiserror::Error)]
pub enum PluginError {
    /// The input stream or one input sample does not suit this plugin.
    #[error("{kind}: unsupported input: {reason}")]
    Input {
        /// The plugin kind (`dewarp`, `bev`, ...).
        kind: &'static str,
        /// What is wrong with it.
        reason: InputError,
    },
    /// A calibration file could not be loaded.
    #[error("calibration {path}")]
    Calibration {
        /// The file, as configured.
        path: String,
        /// The optics crate's reason.
        #[source]
        source: panoptes_optics::CalibError,
    },
    /// A camera model refused a parameter (`fov_deg`).
    #[error("camera {camera}")]
    Model {
        /// The camera's name in the calibration.
        camera: String,
        /// The optics crate's reason.
        #[source]
        source: panoptes_optics::ModelError,
    },
    /// A calibration lacks the camera(s) the plugin needs.
    #[error("{kind}: {reason}")]
    Cameras {
        /// The plugin kind.
        kind: &'static str,
        /// What is missing.
        reason: CameraError,
    },
    /// A configured view is invalid.
    #[error("view")]
    View(#[from] panoptes_config::ViewError),
    /// The remap engine failed (tables, threads, a source image).
    #[error("remap")]
    Remap(#[from] panoptes_remap::RemapError),
    /// A representation or filter refused its parameters or input.
    #[error("representation")]
    Repr(#[from] panoptes_repr::ReprError),
    /// The bird's-eye-view library failed (rig file, tables, composition).
    #[error("bird's-eye view")]
    Bev(#[from] panoptes_bev::BevError),
    /// A worker thread could not be started.
    #[error("cannot spawn the {thread} thread")]
    Spawn {
        /// Which thread.
        thread: &'static str,
        /// The OS's reason.
        #[source]
        source: std::io::Error,
    },
    /// Publishing failed.
    #[error(transparent)]
    Publish(#[from] PublishError),
}

impl PluginError {
    /// An [`Input`](Self::Input) error of plugin `kind`.
    #[must_use]
    pub fn input(kind: &'static str, reason: InputError) -> Self {
        PluginError::Input { kind, reason }
    }

    /// A [`Spawn`](Self::Spawn) error.
    #[must_use]
    pub fn spawn(thread: &'static str, source: std::io::Error) -> Self {
        PluginError::Spawn { thread, source }
    }
}

/// What is wrong with an input stream or sample. No allocation on the variants a sample can
/// cause (hot path); the build-time ones may carry names.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum InputError {
    /// A pixel format the plugin cannot read.
    #[error("it takes {takes} frames, not {}", pixel_format::name(*found))]
    PixelFormat {
        /// The input's `pixel_format` code.
        found: u32,
        /// The formats it takes, as prose.
        takes: &'static str,
    },
    /// A sample's size or pixel format differs from the stream's at build time.
    #[error("input frame geometry changed since configure")]
    GeometryChanged,
    /// One of several inputs changed its pixel format.
    #[error("an input changed its pixel format")]
    FormatChanged,
    /// A set of a multi-input plugin lacks one of its inputs.
    #[error("a set lacks an input")]
    MissingInput,
    /// The output sample does not have the size the plugin publishes.
    #[error("output size mismatch")]
    OutputSize,
    /// A frame larger than the plugin's configured maximum.
    #[error("a {len}-byte frame is larger than the {max} bytes configured")]
    TooLarge {
        /// The frame's length.
        len: u64,
        /// The configured maximum.
        max: u64,
    },
    /// A frame smaller than the reduction factor of a box filter.
    #[error("a {width}x{height} frame is smaller than the factor {factor}")]
    SmallerThanFactor {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// The factor.
        factor: u32,
    },
    /// An event stream without a usable sensor size.
    #[error("event stream without a usable sensor size ({width}x{height})")]
    SensorSize {
        /// Width in the stream's description.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The kind reads one input, but was given several (or is multi-input and was given one).
    #[error("it reads {expected}, not {found}")]
    InputCount {
        /// What the kind reads, as prose.
        expected: &'static str,
        /// How many inputs it was given.
        found: usize,
    },
    /// A camera's image size differs from the event stream's sensor size.
    #[error(
        "camera {camera} is {width}x{height} but the event stream is {sensor_width}x{sensor_height}"
    )]
    SensorMismatch {
        /// The camera.
        camera: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The stream's sensor width.
        sensor_width: u32,
        /// Its sensor height.
        sensor_height: u32,
    },
    /// The rig's camera count and the input count differ.
    #[error("{inputs} inputs but the rig has {cameras} cameras ({names})")]
    RigInputs {
        /// The inputs configured.
        inputs: usize,
        /// The rig's cameras.
        cameras: usize,
        /// Their names.
        names: String,
    },
    /// Two inputs that must agree differ.
    #[error(
        "the two inputs differ ({}x{} {} and {}x{} {}); they must have the same size and pixel \
         format",
        a.0, a.1, pixel_format::name(a.2), b.0, b.1, pixel_format::name(b.2)
    )]
    InputsDiffer {
        /// Width, height and pixel format of the first.
        a: (u32, u32, u32),
        /// Of the second.
        b: (u32, u32, u32),
    },
    /// `calib = "sim"` on a frame that is not a sim-panoramic one.
    #[error(
        "calib = \"sim\" needs a sim-panoramic frame (two square lenses side by side, width = 2 \
         * height), not {width}x{height}"
    )]
    NotSimPanoramic {
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
    },
    /// A camera's image size does not fit the input.
    #[error(
        "camera {camera} is {width}x{height}: it does not fit the {frame_width}x{frame_height} \
         input{half} (a camera fills the frame, or is one half of a frame twice as wide)"
    )]
    CameraSize {
        /// The camera.
        camera: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
        /// The input's width.
        frame_width: u32,
        /// The input's height.
        frame_height: u32,
        /// The configured half, as text (` as half = ...` or empty).
        half: String,
    },
}

/// A calibration lacks what the plugin needs.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CameraError {
    /// The file holds no camera.
    #[error("{path}: no cameras")]
    None {
        /// The calibration file.
        path: String,
    },
    /// The named camera is not in the file.
    #[error("no camera `{camera}` in the calibration (cameras: {names})")]
    Missing {
        /// The configured camera.
        camera: String,
        /// The cameras it holds.
        names: String,
    },
    /// Two cameras are needed.
    #[error("it needs a calibration with two cameras")]
    NeedTwo,
    /// No views configured.
    #[error("no views")]
    NoViews,
    /// The views of one plugin must have one size.
    #[error("the views differ in size")]
    ViewSizes,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chain_keeps_every_cause() {
        let e = PluginError::input(
            "dewarp",
            InputError::PixelFormat {
                found: pixel_format::GRAY16,
                takes: "gray8 or rgb8",
            },
        );
        assert_eq!(
            e.to_string(),
            "dewarp: unsupported input: it takes gray8 or rgb8 frames, not gray16"
        );
        let io = std::io::Error::other("out of threads");
        let e = PluginError::spawn("table", io);
        let chain: Vec<String> =
            std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
                .map(ToString::to_string)
                .collect();
        assert_eq!(chain, ["cannot spawn the table thread", "out of threads"]);
    }
}
