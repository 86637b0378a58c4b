//! What the bridge needs of each stream kind: the header fields it reads, and how a sample
//! becomes bytes and bytes a sample.

use iceoryx2::sample_mut_uninit::SampleMutUninit;
use panoptes_client::{Events, Frames, Imu, Raw, StreamKind, Triggers, ipc};
use panoptes_proto::{EventPacketHeader, FrameHeader, RawPacketHeader};

use crate::wire::Wire;

/// A header the bridge reads.
pub trait BridgeHeader: Wire + core::fmt::Debug + Send + 'static {
    /// Sequence number.
    fn seq(&self) -> u64;
    /// Host `CLOCK_MONOTONIC` at publish, ns.
    fn host_ns(&self) -> u64;
    /// Elements the source lost before this sample (0 for raw headers, which have none).
    fn dropped_before(&self) -> u64;
}

impl BridgeHeader for FrameHeader {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn host_ns(&self) -> u64 {
        self.host_ns
    }
    fn dropped_before(&self) -> u64 {
        self.dropped_before
    }
}

impl BridgeHeader for EventPacketHeader {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn host_ns(&self) -> u64 {
        self.host_ns
    }
    fn dropped_before(&self) -> u64 {
        self.dropped_before
    }
}

impl BridgeHeader for RawPacketHeader {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn host_ns(&self) -> u64 {
        self.host_ns
    }
    fn dropped_before(&self) -> u64 {
        0
    }
}

/// A loaned, unwritten sample of a kind.
pub type Uninit<K> = SampleMutUninit<
    ipc::Service,
    [core::mem::MaybeUninit<<K as StreamKind>::Element>],
    <K as StreamKind>::Header,
>;
/// A written sample of a kind.
pub type Written<K> = iceoryx2::sample_mut::SampleMut<
    ipc::Service,
    [<K as StreamKind>::Element],
    <K as StreamKind>::Header,
>;

/// A stream kind the bridge carries.
pub trait BridgeKind: StreamKind<Header: BridgeHeader, Element: Wire + Send> + Send {
    /// Fills a loan of exactly the message's element count from the message's payload bytes.
    fn fill(sample: Uninit<Self>, payload: &[u8]) -> Written<Self>;
}

macro_rules! bytes_kind {
    ($($k:ty),*) => {$(
        impl BridgeKind for $k {
            fn fill(sample: Uninit<Self>, payload: &[u8]) -> Written<Self> {
                sample.write_from_slice(payload)
            }
        }
    )*};
}
bytes_kind!(Frames, Raw);

macro_rules! element_kind {
    ($($k:ty),*) => {$(
        impl BridgeKind for $k {
            fn fill(sample: Uninit<Self>, payload: &[u8]) -> Written<Self> {
                let size = <<Self as StreamKind>::Element as Wire>::SIZE;
                sample.write_from_fn(|i| Wire::get(&payload[i * size..]))
            }
        }
    )*};
}
element_kind!(Events, Imu, Triggers);
