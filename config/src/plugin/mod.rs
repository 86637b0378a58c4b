//! `[[plugin]]`: nodes that read one stream of another node and publish their own.
//!
//! Adding a plugin kind takes the same three steps as a source kind: a module with the kind's
//! struct (implementing `KindParams` with `CONSUMES = Some(stream)`, and `From<_> for
//! PluginKind`), a variant of [`PluginKind`] with its arm in [`PluginKind::meta`], and one line
//! in [`PLUGIN_KINDS`].

mod bev;
mod downscale;
mod event_frame;
mod event_remap;
mod fault;
mod lens;
mod repr;

use panoptes_proto::Stream;

pub use bev::BevConfig;
pub use downscale::DownscaleConfig;
pub use event_frame::EventFrameConfig;
pub use event_remap::EventRemapConfig;
pub use fault::FaultInjectConfig;
pub use lens::{
    DewarpConfig, DualFisheyeConfig, EquirectConfig, Half, SIM_CALIB, ViewSpec, ViewTable,
};
pub use repr::{
    AccumulatorConfig, ActivityConfig, BafConfig, DecayConfig, HistogramConfig, Schedule,
    TimeSurfaceConfig, VoxelConfig, VoxelNormConfig,
};

use crate::parse::{KindMeta, Registered, register};
use crate::qos::{Qos, QosTable};

/// Every plugin kind, in the order error messages list them.
pub(crate) const PLUGIN_KINDS: &[Registered<PluginKind>] = &[
    register::<DownscaleConfig, PluginKind>(),
    register::<EventFrameConfig, PluginKind>(),
    register::<HistogramConfig, PluginKind>(),
    register::<VoxelConfig, PluginKind>(),
    register::<TimeSurfaceConfig, PluginKind>(),
    register::<AccumulatorConfig, PluginKind>(),
    register::<BafConfig, PluginKind>(),
    register::<ActivityConfig, PluginKind>(),
    register::<DewarpConfig, PluginKind>(),
    register::<EquirectConfig, PluginKind>(),
    register::<DualFisheyeConfig, PluginKind>(),
    register::<EventRemapConfig, PluginKind>(),
    register::<FaultInjectConfig, PluginKind>(),
    register::<BevConfig, PluginKind>(),
];

/// One `[[plugin]]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct PluginConfig {
    /// `name`: unique across sources and plugins; the `<node>` of its service names.
    pub name: String,
    /// `enabled` (default true): a disabled plugin is validated but not started.
    pub enabled: bool,
    /// `input`: the name of the source or plugin whose [`PluginKind::input_stream`] this plugin
    /// reads. Validated to exist, to produce that stream, and not to form a cycle.
    pub input: String,
    /// Every input: `[input]`, or for a multi-input kind (`bev`) the array
    /// `input = ["a", "b", ...]` in order (`input` is its first entry).
    pub inputs: Vec<String>,
    /// `[plugin.qos.<stream>]` tables.
    pub qos: QosTable,
    /// `sched`: the scheduling policy of the node's thread and of the threads that feed it
    /// (`"fifo:N"`, `"rr:N"`, `"other"`, `"nice:N"`, `"batch"`, `"idle"`); `None` leaves the
    /// daemon's own. A policy the process may not use is a warning when the node starts.
    pub sched: Option<panoptes_proto::sched::SchedPolicy>,
    /// `cpus = [..]`: the CPUs those threads may run on; `None` leaves the daemon's own.
    pub cpus: Option<Vec<usize>>,
    /// `kind` and the kind's own keys.
    pub kind: PluginKind,
}

impl PluginConfig {
    /// The streams this plugin publishes.
    #[must_use]
    pub fn streams(&self) -> &'static [Stream] {
        self.kind.streams()
    }

    /// The QoS to publish `stream` with: the file's keys over [`Qos::default_for`].
    #[must_use]
    pub fn resolved_qos(&self, stream: Stream) -> Qos {
        self.qos.resolved(stream)
    }
}

/// The kind of a plugin and its kind-specific settings.
///
/// Deliberately exhaustive: a new kind is a compile error wherever kinds are matched, so the
/// daemon cannot silently ignore it.
#[derive(Debug, Clone, PartialEq)]
pub enum PluginKind {
    /// `downscale`: frames in, frames out, smaller by an integer factor.
    Downscale(DownscaleConfig),
    /// `event-frame`: events in, frames out (an image of the events of each period).
    EventFrame(EventFrameConfig),
    /// `histogram`: events in, (2, H, W) u16 counts out.
    Histogram(HistogramConfig),
    /// `voxel`: events in, (bins, H, W) f32 voxel grids out.
    Voxel(VoxelConfig),
    /// `timesurface`: events in, (2, H, W) f32 time surfaces out.
    TimeSurface(TimeSurfaceConfig),
    /// `accumulator`: events in, (H, W) f32 potential surfaces out.
    Accumulator(AccumulatorConfig),
    /// `baf`: events in, the events the background-activity filter keeps out.
    Baf(BafConfig),
    /// `activity`: events in, a per-pixel rate map out, statistics in the status report.
    Activity(ActivityConfig),
    /// `dewarp`: fisheye frames in, one plane per virtual pinhole view out.
    Dewarp(DewarpConfig),
    /// `equirect`: fisheye frames in, an equirectangular panorama out.
    Equirect(EquirectConfig),
    /// `dual-fisheye`: side-by-side dual-fisheye frames in, a stitched panorama out.
    DualFisheye(DualFisheyeConfig),
    /// `event-remap`: events in, events in a virtual view's pixel grid out, plus the
    /// sensor's per-pixel bearing vectors (frames, published once).
    EventRemap(EventRemapConfig),
    /// `fault-inject`: frames in, the same frames out; panics or stalls on purpose (a
    /// diagnostic for the supervision).
    FaultInject(FaultInjectConfig),
    /// `bev`: the frames of a surround rig's cameras (several inputs) in, a bird's-eye view
    /// out.
    Bev(BevConfig),
}

impl PluginKind {
    /// The `kind = "..."` value (`"downscale"`).
    #[must_use]
    pub fn kind_name(&self) -> &'static str {
        self.meta().kind
    }

    /// The streams a plugin of this kind publishes.
    #[must_use]
    pub fn streams(&self) -> &'static [Stream] {
        self.meta().produces
    }

    /// The stream a plugin of this kind reads from its input.
    #[must_use]
    pub fn input_stream(&self) -> Stream {
        // Every registered plugin kind consumes a stream (checked by a unit test).
        self.meta().consumes.unwrap_or(Stream::Frames)
    }

    /// Whether this kind reads several inputs (`input = ["a", "b", ...]`).
    #[must_use]
    pub fn multi_input(&self) -> bool {
        self.meta().multi_input
    }

    /// Most inputs this kind reads (`dual-fisheye`: 2, one lens each; multi-input kinds: any).
    #[must_use]
    pub fn max_inputs(&self) -> usize {
        self.meta().max_inputs
    }

    /// Every known plugin kind name.
    pub fn known_kinds() -> impl Iterator<Item = &'static str> {
        PLUGIN_KINDS.iter().map(|r| r.meta.kind)
    }

    /// Takes relative file names (a fisheye plugin's `calib`) from `base`, the config file's
    /// directory.
    pub(crate) fn resolve_paths(&mut self, base: &std::path::Path) {
        let calib = match self {
            PluginKind::Dewarp(c) => &mut c.calib,
            PluginKind::Equirect(c) => &mut c.calib,
            PluginKind::DualFisheye(c) => &mut c.calib,
            PluginKind::EventRemap(c) => &mut c.calib,
            PluginKind::Bev(c) => &mut c.rig,
            _ => return,
        };
        lens::resolve(calib, base);
    }

    fn meta(&self) -> KindMeta {
        match self {
            PluginKind::Downscale(_) => KindMeta::of::<DownscaleConfig>(),
            PluginKind::EventFrame(_) => KindMeta::of::<EventFrameConfig>(),
            PluginKind::Histogram(_) => KindMeta::of::<HistogramConfig>(),
            PluginKind::Voxel(_) => KindMeta::of::<VoxelConfig>(),
            PluginKind::TimeSurface(_) => KindMeta::of::<TimeSurfaceConfig>(),
            PluginKind::Accumulator(_) => KindMeta::of::<AccumulatorConfig>(),
            PluginKind::Baf(_) => KindMeta::of::<BafConfig>(),
            PluginKind::Activity(_) => KindMeta::of::<ActivityConfig>(),
            PluginKind::Dewarp(_) => KindMeta::of::<DewarpConfig>(),
            PluginKind::Equirect(_) => KindMeta::of::<EquirectConfig>(),
            PluginKind::DualFisheye(_) => KindMeta::of::<DualFisheyeConfig>(),
            PluginKind::EventRemap(_) => KindMeta::of::<EventRemapConfig>(),
            PluginKind::FaultInject(_) => KindMeta::of::<FaultInjectConfig>(),
            PluginKind::Bev(_) => KindMeta::of::<BevConfig>(),
        }
    }
}
