//! `[[source]]`: nodes that produce data (cameras, simulators, replays).
//!
//! Adding a source kind takes three steps: a module with the kind's struct (deriving
//! `Deserialize` with `#[serde(default, deny_unknown_fields)]`, implementing `KindParams` and
//! `From<_> for SourceKind`), a variant of [`SourceKind`] with its arm in
//! [`SourceKind::meta`], and one line in [`SOURCE_KINDS`].

mod davis346;
mod evk4;
mod replay;
mod sim_events;
mod sim_panoramic;
mod sim_surround;
mod test_frames;
mod uvc;
mod v4l2;

use panoptes_proto::Stream;
use serde::Deserialize;

pub use davis346::{DAVIS346_BIASES, Davis346Config, check_davis346_bias};
pub use evk4::Evk4Config;
pub use replay::ReplayConfig;
pub use sim_events::SimEventsConfig;
pub use sim_panoramic::{SimLens, SimPanoramicConfig};
pub use sim_surround::{SIM_RIG, SimSurroundConfig};
pub use test_frames::{TestFrameFormat, TestFramesConfig};
pub use uvc::{UvcCodec, UvcConfig, UvcEmulatedScene, UvcModel, UvcOutput};
pub use v4l2::{V4l2Config, V4l2Exposure, V4l2Format};

use crate::parse::{KindMeta, Registered, register};
use crate::qos::{Qos, QosTable};

/// Every source kind, in the order error messages list them.
pub(crate) const SOURCE_KINDS: &[Registered<SourceKind>] = &[
    register::<SimPanoramicConfig, SourceKind>(),
    register::<SimEventsConfig, SourceKind>(),
    register::<TestFramesConfig, SourceKind>(),
    register::<ReplayConfig, SourceKind>(),
    register::<Davis346Config, SourceKind>(),
    register::<Evk4Config, SourceKind>(),
    register::<UvcConfig, SourceKind>(),
    register::<V4l2Config, SourceKind>(),
    register::<SimSurroundConfig, SourceKind>(),
];

/// One `[[source]]` table.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceConfig {
    /// `name`: unique across sources and plugins; the `<node>` of its service names.
    pub name: String,
    /// `enabled` (default true): a disabled source is validated but not started.
    pub enabled: bool,
    /// `[source.qos.<stream>]` tables.
    pub qos: QosTable,
    /// `sched`: the scheduling policy of the node's thread and of the threads that feed it
    /// (`"fifo:N"`, `"rr:N"`, `"other"`, `"nice:N"`, `"batch"`, `"idle"`); `None` leaves the
    /// daemon's own. A policy the process may not use is a warning when the node starts.
    pub sched: Option<panoptes_proto::sched::SchedPolicy>,
    /// `cpus = [..]`: the CPUs those threads may run on; `None` leaves the daemon's own.
    pub cpus: Option<Vec<usize>>,
    /// `kind` and the kind's own keys.
    pub kind: SourceKind,
}

impl SourceConfig {
    /// The streams this source publishes.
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

/// The kind of a source and its kind-specific settings.
///
/// Deliberately exhaustive: a new kind is a compile error wherever kinds are matched, so the
/// daemon cannot silently ignore it.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceKind {
    /// `sim-panoramic`: a simulated dual-fisheye panoramic camera.
    SimPanoramic(SimPanoramicConfig),
    /// `sim-events`: a simulated event camera.
    SimEvents(SimEventsConfig),
    /// `test-frames`: frames of the deterministic test pattern.
    TestFrames(TestFramesConfig),
    /// `replay`: an event file played as a live camera.
    Replay(ReplayConfig),
    /// `davis346`: an iniVation DAVIS346 event camera over USB (or its emulator).
    Davis346(Davis346Config),
    /// `sim-surround`: one camera of a simulated surround rig.
    SimSurround(SimSurroundConfig),
    /// `evk4`: a Prophesee EVK4 event camera over USB (or its emulator).
    Evk4(Evk4Config),
    /// `uvc`: a UVC camera (RICOH THETA, ...) through the user-space UVC driver (or its
    /// emulator).
    Uvc(UvcConfig),
    /// `v4l2`: a camera the kernel drives, captured through V4L2 (or the fake V4L2 layer).
    V4l2(V4l2Config),
}

impl SourceKind {
    /// The `kind = "..."` value (`"sim-panoramic"`).
    #[must_use]
    pub fn kind_name(&self) -> &'static str {
        self.meta().kind
    }

    /// The streams a source of this kind publishes.
    #[must_use]
    pub fn streams(&self) -> &'static [Stream] {
        self.meta().produces
    }

    /// Every known source kind name.
    pub fn known_kinds() -> impl Iterator<Item = &'static str> {
        SOURCE_KINDS.iter().map(|r| r.meta.kind)
    }

    fn meta(&self) -> KindMeta {
        match self {
            SourceKind::SimPanoramic(_) => KindMeta::of::<SimPanoramicConfig>(),
            SourceKind::SimEvents(_) => KindMeta::of::<SimEventsConfig>(),
            SourceKind::TestFrames(_) => KindMeta::of::<TestFramesConfig>(),
            SourceKind::Replay(_) => KindMeta::of::<ReplayConfig>(),
            SourceKind::Davis346(_) => KindMeta::of::<Davis346Config>(),
            SourceKind::SimSurround(_) => KindMeta::of::<SimSurroundConfig>(),
            SourceKind::Evk4(_) => KindMeta::of::<Evk4Config>(),
            SourceKind::Uvc(_) => KindMeta::of::<UvcConfig>(),
            SourceKind::V4l2(_) => KindMeta::of::<V4l2Config>(),
        }
    }
}

/// What a simulated sensor shows.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Pattern {
    /// A moving procedural scene.
    #[default]
    Scene,
    /// The deterministic test pattern of `panoptes_proto::pattern`, for end-to-end checks.
    Test,
}

/// `serial` of a USB camera: at most 64 printable ASCII characters without spaces.
pub(crate) fn check_usb_serial(check: &mut crate::parse::Check<'_>, serial: &str) {
    if serial.len() > 64 || !serial.bytes().all(|b| b.is_ascii_graphic()) {
        check.fail(
            "serial",
            format!(
                "invalid serial number {serial:?}: at most 64 printable ASCII characters without spaces"
            ),
        );
    }
}

/// The emulated cable's schedule of a USB camera: `emulate_unplug_every_ms` (0 = never, else
/// 10..=3600000) and `emulate_unplugged_ms` (1..=60000, less than half the period).
pub(crate) fn check_unplug_schedule(
    check: &mut crate::parse::Check<'_>,
    every_ms: u32,
    unplugged_ms: u32,
) {
    let every_ok =
        every_ms == 0 || check.range("emulate_unplug_every_ms", every_ms, 10..=3_600_000);
    if check.range("emulate_unplugged_ms", unplugged_ms, 1..=60_000)
        && every_ok
        && every_ms != 0
        && unplugged_ms * 2 >= every_ms
    {
        check.fail(
            "emulate_unplugged_ms",
            format!(
                "must be less than half of emulate_unplug_every_ms = {every_ms} (got {unplugged_ms})"
            ),
        );
    }
}
