//! The user-space UVC driver on an isochronous camera (as most webcams stream): the emulator
//! presents alternate settings of 128 to 3 x 1024 bytes per microframe, the driver selects
//! the one the committed payload size needs, streams isochronous packets (one payload each,
//! empty packets while nothing is due, short payloads) and assembles them into frames that
//! decode to the emulator's pictures; packets lost on the bus and ERR payloads are dropped
//! frames, counted, never handed out.
#![allow(clippy::unwrap_used, reason = "tests panic on unexpected errors")]

use std::time::{Duration, Instant};

use panoptes_usb::{EmulatedTransport, Transport};
use panoptes_uvc::codec::{MjpegDecoder, OutputFormat, i420_to_nv12, psnr_db, rgb_to_i420};
use panoptes_uvc::descriptor::{Codec, TransferType, parse_configuration};
use panoptes_uvc::device::{IsoAlt, StreamRequest, UvcCamera, UvcError};
use panoptes_uvc::emulator::{CameraModel, Faults, SimScene, UvcEmulator};

const SEED: u64 = 5;
const W: usize = 640;
const H: usize = 320;

fn model(payload: u32) -> CameraModel {
    CameraModel::mjpeg_camera(
        0x1234,
        0x5678,
        "iso fisheye",
        "ISO1",
        &[(W as u16, H as u16)],
    )
    .isochronous(payload)
}

fn truth_nv12(scene: &mut SimScene, t_us: i64) -> Vec<u8> {
    let mut rgb = vec![0u8; W * H * 3];
    scene.picture(t_us, W as u32, H as u32, &mut rgb);
    let mut i420 = vec![0u8; W * H * 3 / 2];
    rgb_to_i420(&rgb, W, H, &mut i420);
    let mut nv12 = vec![0u8; W * H * 3 / 2];
    i420_to_nv12(&i420, W, H, &mut nv12);
    nv12
}

#[test]
fn alternate_settings_parse_back_and_the_payload_picks_one() {
    let d = parse_configuration(&model(3072).configuration_descriptor()).unwrap();
    let s = &d.streaming[0];
    assert!(s.is_isochronous());
    assert_eq!(s.alt_settings.len(), 6);
    assert!(s.alt_settings[0].endpoints.is_empty());
    let e = s.alt_settings[5].endpoints[0];
    assert_eq!(e.transfer, TransferType::Isochronous);
    assert_eq!((e.max_packet, e.transactions), (1024, 3));
    assert_eq!(s.iso_alt_for(100).unwrap().0, 1);
    assert_eq!(s.iso_alt_for(600).unwrap().0, 3);
    assert_eq!(s.iso_alt_for(2048).unwrap().0, 4);
    assert_eq!(s.iso_alt_for(3072).unwrap().0, 5);
    assert!(s.iso_alt_for(3073).is_none());
    assert_eq!(s.iso_max_bytes(), 3072);
}

/// Streams `frames` frames with `faults`; returns (decoded, dropped by the assembler, iso
/// packet errors, the negotiated alternate setting).
fn run(payload: u32, faults: Faults, frames: u64) -> (u64, u64, u64, Option<IsoAlt>) {
    let mut emu = UvcEmulator::new(model(payload), Box::new(SimScene::equirect(SEED)), 3);
    emu.set_faults(faults);
    let transport = EmulatedTransport::new(emu);
    let shared = transport.shared();
    let mut cam = UvcCamera::open(transport).unwrap();
    let n = cam
        .negotiate(&StreamRequest {
            codec: Codec::Mjpeg,
            width: W as u16,
            height: H as u16,
            fps: 30.0,
        })
        .unwrap();
    assert_eq!(n.control.max_payload_transfer_size, payload);
    // The ground truth first (rendering it takes longer than the ring of 32 transfers, 128 ms
    // of packets, holds).
    let mut scene = SimScene::equirect(SEED);
    let truths: Vec<Vec<u8>> = (0..3).map(|k| truth_nv12(&mut scene, k * 16_666)).collect();
    let mut stream = cam.start(128).unwrap();
    assert!(stream.is_isochronous());
    let mut dec = MjpegDecoder::new();
    let mut nv12 = vec![0u8; W * H * 3 / 2];
    let mut decoded = 0u64;
    let deadline = Instant::now() + Duration::from_secs(30);
    while decoded + stream.stats().dropped_frames < frames {
        assert!(
            Instant::now() < deadline,
            "{decoded} frames, {:?}",
            stream.stats()
        );
        stream
            .poll(Duration::from_millis(50), 4096, |f| {
                let k = ((f.t_us.unwrap() + 16_666) / 33_333) as usize;
                dec.decode(
                    f.frame.data,
                    W as u32,
                    H as u32,
                    OutputFormat::Nv12,
                    &mut nv12,
                )
                .unwrap();
                let p = psnr_db(&truths[k % 3], &nv12);
                assert!(p > 30.0, "frame {k}: {p:.1} dB");
                decoded += 1;
            })
            .unwrap();
    }
    let dropped = stream.stats().dropped_frames;
    let errors = stream.iso_packet_errors();
    assert_eq!(stream.lost_buffers(), 0, "the host ring overflowed");
    cam.stop(stream).unwrap();
    // Back on alternate setting 0: the device stopped streaming.
    assert!(!shared.lock().unwrap().is_streaming());
    (decoded, dropped, errors, n.iso)
}

#[test]
fn frames_arrive_over_isochronous_packets_and_match_the_source() {
    let (decoded, dropped, errors, iso) = run(3072, Faults::default(), 6);
    assert_eq!(
        iso,
        Some(IsoAlt {
            alt: 5,
            packet_bytes: 3072
        })
    );
    assert_eq!((dropped, errors), (0, 0));
    assert!(decoded >= 6);
    // A small payload size takes a small alternate setting (and still streams, slower).
    let (decoded, _, _, iso) = run(1000, Faults::default(), 2);
    assert_eq!(iso.unwrap().alt, 3);
    assert!(decoded >= 2);
}

#[test]
fn lost_packets_and_error_payloads_are_dropped_frames_counted() {
    let faults = Faults {
        lost_packet_every: 97,
        error_every: 4,
        short_payloads: true,
        ..Faults::default()
    };
    let (decoded, dropped, errors, _) = run(3072, faults, 12);
    assert!(errors > 0, "no lost packets");
    assert!(dropped > 0, "no dropped frames");
    // Every frame handed out decoded and matched (checked in run).
    assert!(decoded + dropped >= 12);
}

#[test]
fn a_transport_without_isochronous_streaming_is_refused_clearly() {
    /// The emulated transport with its isochronous streaming hidden.
    #[derive(Debug)]
    struct BulkOnly(EmulatedTransport<UvcEmulator>);
    impl Transport for BulkOnly {
        fn info(&self) -> &panoptes_usb::DeviceInfo {
            self.0.info()
        }
        fn control_in(
            &mut self,
            t: u8,
            r: u8,
            v: u16,
            i: u16,
            b: &mut [u8],
            d: Duration,
        ) -> Result<usize, panoptes_usb::TransferError> {
            self.0.control_in(t, r, v, i, b, d)
        }
        fn control_out(
            &mut self,
            t: u8,
            r: u8,
            v: u16,
            i: u16,
            b: &[u8],
            d: Duration,
        ) -> Result<usize, panoptes_usb::TransferError> {
            self.0.control_out(t, r, v, i, b, d)
        }
        fn bulk_out(
            &mut self,
            e: u8,
            b: &[u8],
            d: Duration,
        ) -> Result<usize, panoptes_usb::TransferError> {
            self.0.bulk_out(e, b, d)
        }
        fn bulk_in(
            &mut self,
            e: u8,
            b: &mut [u8],
            d: Duration,
        ) -> Result<usize, panoptes_usb::TransferError> {
            self.0.bulk_in(e, b, d)
        }
        fn clear_halt(&mut self, e: u8) -> Result<(), panoptes_usb::TransferError> {
            self.0.clear_halt(e)
        }
        fn start_stream(
            &mut self,
            c: panoptes_usb::StreamConfig,
        ) -> Result<panoptes_usb::BulkStream, panoptes_usb::StreamError> {
            self.0.start_stream(c)
        }
        fn claim_interface(&mut self, i: u8) -> Result<(), panoptes_usb::TransferError> {
            self.0.claim_interface(i)
        }
        fn set_alternate_setting(
            &mut self,
            i: u8,
            a: u8,
        ) -> Result<(), panoptes_usb::TransferError> {
            self.0.set_alternate_setting(i, a)
        }
    }
    let emu = UvcEmulator::new(model(3072), Box::new(SimScene::equirect(1)), 1);
    let mut cam = UvcCamera::open(BulkOnly(EmulatedTransport::new(emu))).unwrap();
    cam.negotiate(&StreamRequest {
        codec: Codec::Mjpeg,
        width: W as u16,
        height: H as u16,
        fps: 30.0,
    })
    .unwrap();
    let e = cam.start(8).unwrap_err();
    assert!(matches!(e, UvcError::Isochronous), "{e:?}");
    assert_eq!(
        e.to_string(),
        "the camera streams isochronously, which this USB transport does not support; use the v4l2 source"
    );
}
