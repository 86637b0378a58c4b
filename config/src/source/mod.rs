//! `[[source]]`: nodes that produce data (cameras, simulators, replays).
//!
//! Adding a source kind takes three steps: a module with the kind's struct (deriving
//! `Deserialize` with `#[serde(default, deny_unknown_fields)]`, implementing `KindParams` and
//! `From<_> for SourceKind`), a variant of [`SourceKind`] with its arm in
//! [`SourceKind::meta`], and one line in [`SOURCE_KINDS`].

mod davis346;
mod replay;
mod sim_events;
mod sim_panoramic;
mod test_frames;

use panoptes_proto::Stream;
use serde::Deserialize;

pub use davis346::Davis346Config;
pub use replay::ReplayConfig;
pub use sim_events::SimEventsConfig;
pub use sim_panoramic::SimPanoramicConfig;
pub use test_frames::{TestFrameFormat, TestFramesConfig};

use crate::parse::{KindMeta, Registered, register};
use crate::qos::{Qos, QosTable};

/// Every source kind, in the order error messages list them.
pub(crate) const SOURCE_KINDS: &[Registered<SourceKind>] = &[
    register::<SimPanoramicConfig, SourceKind>(),
    register::<SimEventsConfig, SourceKind>(),
    register::<TestFramesConfig, SourceKind>(),
    register::<ReplayConfig, SourceKind>(),
    register::<Davis346Config, SourceKind>(),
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
