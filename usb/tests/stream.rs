//! The bulk-in ring over an emulator: delivery, overflow accounting, errors.
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use panoptes_usb::{
    BulkIn, DeviceEmulator, DeviceInfo, EmulatedTransport, StreamConfig, StreamError,
    TransferError, Transport,
};

/// Streams consecutive u32 counters as fast as asked; can be unplugged.
#[derive(Debug, Default)]
struct Counter {
    next: u32,
    unplugged: bool,
}

impl DeviceEmulator for Counter {
    fn info(&self) -> DeviceInfo {
        DeviceInfo::emulated(1, 2, "C")
    }
    fn bulk_in(&mut self, _endpoint: u8, buf: &mut [u8]) -> Result<BulkIn, TransferError> {
        if self.unplugged {
            return Err(TransferError::NoDevice);
        }
        buf[..4].copy_from_slice(&self.next.to_le_bytes());
        self.next += 1;
        Ok(BulkIn::Data(4))
    }
}

#[test]
fn a_stalled_consumer_overflows_counted_and_flagged() {
    let mut t = EmulatedTransport::new(Counter::default());
    let stream = t.start_stream(StreamConfig::new(0x81, 16, 4)).unwrap();
    // Do not read for a while: the ring fills, the rest goes to the throw-away buffer.
    std::thread::sleep(Duration::from_millis(50));
    let stats = stream.stats();
    assert_eq!(stats.buffers, 4, "the ring holds 4");
    assert!(stats.overflow_buffers > 0);
    let mut seen = Vec::new();
    for _ in 0..4 {
        let b = stream.next_buffer(Duration::from_secs(1)).unwrap().unwrap();
        assert!(!b.first_after_overflow());
        seen.push(u32::from_le_bytes(b[..4].try_into().unwrap()));
    }
    assert_eq!(seen, vec![0, 1, 2, 3]);
    let b = stream.next_buffer(Duration::from_secs(1)).unwrap().unwrap();
    let first = u32::from_le_bytes(b[..4].try_into().unwrap());
    assert!(b.first_after_overflow());
    // Exactly the counters in between were lost, and the counters say so.
    assert_eq!(u64::from(first - 4), b.dropped_before());
    assert!(stream.stats().overflow_buffers >= b.dropped_before());
}

#[test]
fn an_unplugged_device_ends_the_stream_with_its_error() {
    let mut t = EmulatedTransport::new(Counter::default());
    let stream = t.start_stream(StreamConfig::new(0x81, 16, 2)).unwrap();
    t.emulator().unplugged = true;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match stream.next_buffer(Duration::from_millis(100)) {
            Ok(_) => assert!(Instant::now() < deadline),
            Err(e) => {
                assert_eq!(e, StreamError::Transfer(TransferError::NoDevice));
                break;
            }
        }
    }
}

#[test]
fn invalid_stream_config_is_refused() {
    let mut t = EmulatedTransport::new(Counter::default());
    assert_eq!(
        t.start_stream(StreamConfig::new(0x81, 0, 2)).unwrap_err(),
        StreamError::InvalidConfig
    );
}
