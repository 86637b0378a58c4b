//! `[[source]]`: nodes that produce data (cameras, simulators, replays).
//!
//! Adding a source kind: a module with the kind's struct (deriving `Deserialize` with
//! `#[serde(default, deny_unknown_fields)]` and implementing `KindParams` with
//! `CONSUMES = None`), its `mod` line below and one line in
//! [`source_kinds!`](crate::source_kinds). The enum variant, the registry entry, the kind lists
//! of error messages and the daemon's dispatch all come from that line.

mod davis346;
mod evk4;
mod evk4_features;
mod replay;
mod sim_events;
mod sim_panoramic;
mod sim_surround;
mod test_frames;
mod uvc;
mod v4l2;

use panoptes_proto::Stream;
use serde::Deserialize;

pub use davis346::{DAVIS346_BIASES, Davis346BiasError, check_davis346_bias};
pub use evk4::{BIAS_OFFSET_RANGES, EVK4_EMULATED_BOARDS};
pub use evk4_features::{Evk4Etf, Evk4RoiMode, Evk4Sync};
pub use sim_panoramic::SimLens;
pub use sim_surround::SIM_RIG;
pub use test_frames::TestFrameFormat;
pub use uvc::{UvcCodec, UvcEmulatedScene, UvcModel, UvcOutput};
pub use v4l2::{V4l2Exposure, V4l2Format};

use crate::kind::define_kinds;
use crate::qos::{Qos, QosTable};

/// The source kinds, one line each: the variant of [`SourceKind`] (documented by the line's
/// doc comment) and the kind's parameter struct, `module::Struct`. The order is the order error
/// messages list the kinds in.
///
/// `source_kinds!(m args...)` expands to `m! { [args...] table }`: this crate makes
/// [`SourceKind`] and its registry from the table, the daemon its build dispatch.
#[macro_export]
macro_rules! source_kinds {
    ($then:ident $($args:tt)*) => {
        $then! {
            [$($args)*]
            /// `sim-panoramic`: a simulated dual-fisheye panoramic camera.
            SimPanoramic(sim_panoramic::SimPanoramicConfig),
            /// `sim-events`: a simulated event camera.
            SimEvents(sim_events::SimEventsConfig),
            /// `test-frames`: frames of the deterministic test pattern.
            TestFrames(test_frames::TestFramesConfig),
            /// `replay`: an event file played as a live camera.
            Replay(replay::ReplayConfig),
            /// `davis346`: an iniVation DAVIS346 event camera over USB (or its emulator).
            Davis346(davis346::Davis346Config),
            /// `evk4`: a Prophesee EVK4 event camera over USB (or its emulator).
            Evk4(evk4::Evk4Config),
            /// `uvc`: a UVC camera (RICOH THETA, ...) through the user-space UVC driver (or its
            /// emulator).
            Uvc(uvc::UvcConfig),
            /// `v4l2`: a camera the kernel drives, captured through V4L2 (or the fake V4L2
            /// layer).
            V4l2(v4l2::V4l2Config),
            /// `sim-surround`: one camera of a simulated surround rig.
            SimSurround(sim_surround::SimSurroundConfig),
        }
    };
}

source_kinds!(
    define_kinds
    /// The kind of a source and its kind-specific settings.
    ///
    /// Deliberately exhaustive: a new kind is a compile error wherever kinds are matched, so
    /// the daemon cannot silently ignore it.
    SourceKind,
    SOURCE_KINDS
);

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
pub(crate) fn check_usb_serial(check: &mut crate::table::Check<'_>, serial: &str) {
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
    check: &mut crate::table::Check<'_>,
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
