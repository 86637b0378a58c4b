//! Both emulators unplug and replug on command (through their `Cable`), 50 times each: the
//! streaming driver sees `NoDevice`, the stale device stays dead after the replug, and a fresh
//! open on the same cable streams again.
#![allow(clippy::unwrap_used)]

use std::sync::Arc;
use std::time::{Duration, Instant};

use panoptes_drivers::cable::Cable;
use panoptes_drivers::davis346::{Davis346, Davis346Config, Davis346Emulator, Timings};
use panoptes_drivers::evk4::emulator::Recording;
use panoptes_drivers::evk4::{Evk4, Evk4Config, Evk4Emulator};
use panoptes_usb::{BulkStream, EmulatedTransport, StreamError, TransferError};

const CYCLES: usize = 50;

/// Waits for the stream to end with `NoDevice` after an unplug.
fn wait_gone(stream: &BulkStream) {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match stream.next_buffer(Duration::from_millis(20)) {
            Err(e) => {
                assert_eq!(e, StreamError::Transfer(TransferError::NoDevice));
                return;
            }
            Ok(_) => assert!(Instant::now() < deadline, "no NoDevice after the unplug"),
        }
    }
}

/// The first data buffer of a fresh stream.
fn first_data(stream: &BulkStream) -> usize {
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        if let Some(b) = stream.next_buffer(Duration::from_millis(50)).unwrap()
            && !b.is_empty()
        {
            return b.len();
        }
        assert!(Instant::now() < deadline, "no data after the replug");
    }
}

#[test]
fn the_davis346_emulator_unplugs_and_replugs_fifty_times() {
    let cable = Arc::new(Cable::new());
    let config = Davis346Config {
        aps: false,
        timings: Timings::NONE,
        ..Davis346Config::default()
    };
    for cycle in 0..CYCLES {
        let emu = Davis346Emulator::new(1e6, cycle as u64).on_cable(Arc::clone(&cable));
        let mut cam = Davis346::open(EmulatedTransport::new(emu)).unwrap();
        cam.configure(&config).unwrap();
        let stream = cam.start().unwrap();
        assert!(first_data(&stream) > 0, "cycle {cycle}");
        cable.unplug();
        wait_gone(&stream);
        // The old handle stays dead after the replug.
        cable.replug();
        assert!(
            cam.read(6, 0).is_err(),
            "cycle {cycle}: stale handle answered"
        );
        drop(stream);
    }
    assert_eq!(cable.generation(), CYCLES as u64);
}

#[test]
fn the_evk4_emulator_unplugs_and_replugs_fifty_times() {
    let cable = Arc::new(Cable::new());
    // A small synthetic EVT 3.0 recording: TIME_HIGH, then TIME_LOW + ADDR_Y + ADDR_X words.
    let mut w: Vec<u16> = vec![0x8000];
    for i in 0..2000u16 {
        w.extend([0x6000 | (i % 4096), i % 720, 0x2000 | (i % 1280)]);
    }
    let rec = Arc::new(Recording::from_words(
        w.iter().flat_map(|v| v.to_le_bytes()).collect(),
    ));
    let config = Evk4Config {
        delays: false,
        transfers: 4,
        transfer_len: 4096,
        ..Evk4Config::default()
    };
    for cycle in 0..CYCLES {
        let emu = Evk4Emulator::on_cable(Arc::clone(&rec), 0.0, true, Arc::clone(&cable));
        let mut cam = Evk4::open(EmulatedTransport::new(emu)).unwrap();
        cam.configure(&config).unwrap();
        let stream = cam.start().unwrap();
        assert!(first_data(&stream) > 0, "cycle {cycle}");
        cable.unplug();
        wait_gone(&stream);
        cable.replug();
        assert!(
            cam.read_register(0x9008).unwrap_err().is_gone(),
            "cycle {cycle}: stale handle answered"
        );
        drop(stream);
    }
    assert_eq!(cable.generation(), CYCLES as u64);
}
