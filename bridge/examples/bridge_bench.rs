//! The bridge benchmark's load and probes (`bridge/bench.sh` runs them across two network
//! namespaces):
//!
//! - `ipc-pub`: publishes frames of a given size into a local iceoryx2 service (as the daemon
//!   does, `host_ns` stamped at send) at a rate, or as fast as the subscribers take them;
//! - `ipc-sub`: receives them (on the other host, from the importing bridge) and prints one
//!   JSON line: count, losses, latency p50/p99 (publish `host_ns` to receive; the namespaces
//!   share `CLOCK_MONOTONIC`), throughput, frame size;
//! - `zpub` / `zsub`: the same over a plain zenoh publisher / subscriber pair (the baseline:
//!   what the bridge adds is the two shared-memory hops and its copies).

use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use panoptes_client::{
    Frames, SubscribeOptions, ipc, monotonic_ns, subscribe, testing::TestPublisher,
};
use panoptes_proto::{FrameHeader, pixel_format};
use serde_json::json;
use zenoh::Wait as _;

#[derive(Debug, Parser)]
struct Args {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Debug, Subcommand)]
enum Mode {
    /// Publish frames into iceoryx2.
    IpcPub {
        #[arg(long)]
        service: String,
        /// Payload bytes (a GRAY8 row), unless --width/--height are given.
        #[arg(long, default_value_t = 64)]
        size: usize,
        /// An RGB8 image of this width and height instead.
        #[arg(long)]
        width: Option<u32>,
        #[arg(long)]
        height: Option<u32>,
        /// Frames per second (0: back to back).
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Receive frames from iceoryx2.
    IpcSub {
        #[arg(long)]
        service: String,
        #[arg(long, default_value_t = 1000)]
        count: u64,
        #[arg(long, default_value_t = 30.0)]
        timeout_s: f64,
    },
    /// Publish over plain zenoh.
    Zpub {
        #[arg(long)]
        connect: String,
        #[arg(long, default_value_t = 64)]
        size: usize,
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
    },
    /// Receive over plain zenoh.
    Zsub {
        #[arg(long)]
        listen: String,
        #[arg(long, default_value_t = 1000)]
        count: u64,
        #[arg(long, default_value_t = 30.0)]
        timeout_s: f64,
    },
}

const KEY: &str = "bench/plain";

fn main() -> anyhow::Result<()> {
    match Args::parse().mode {
        Mode::IpcPub {
            service,
            size,
            width,
            height,
            rate,
            seconds,
        } => {
            let (w, h, fmt, len) = match (width, height) {
                (Some(w), Some(h)) => (w, h, pixel_format::RGB8, (w * h * 3) as usize),
                _ => (size as u32, 1, pixel_format::GRAY8, size),
            };
            let publisher =
                TestPublisher::<Frames>::create(ipc::domain().as_deref(), &service, 1, len)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut data = vec![0u8; len];
            for (i, b) in data.iter_mut().enumerate() {
                *b = (i * 7 % 251) as u8;
            }
            let t0 = Instant::now();
            let period = (rate > 0.0).then(|| Duration::from_secs_f64(1.0 / rate));
            let mut seq = 0u64;
            while t0.elapsed().as_secs_f64() < seconds {
                if let Some(p) = period {
                    let due = t0 + p * u32::try_from(seq).unwrap_or(u32::MAX);
                    if let Some(wait) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                }
                let header = FrameHeader {
                    seq,
                    host_ns: monotonic_ns(),
                    payload_len: len as u64,
                    width: w,
                    height: h,
                    stride: if fmt == pixel_format::RGB8 { w * 3 } else { w },
                    pixel_format: fmt,
                    ..FrameHeader::default()
                };
                publisher
                    .send(header, &data)
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                seq += 1;
            }
            println!(
                "{}",
                json!({"published": seq, "seconds": t0.elapsed().as_secs_f64()})
            );
        }
        Mode::IpcSub {
            service,
            count,
            timeout_s,
        } => {
            let node = ipc::node("bridge-bench")?;
            let options = SubscribeOptions {
                wait_for_service: Some(Duration::from_secs_f64(timeout_s)),
                ..SubscribeOptions::default()
            };
            let mut sub = subscribe::<Frames>(&node, &service, &options)?;
            let mut m = Measure::new(count);
            while m.lat_us.len() < count as usize {
                let Some(s) = sub.recv_timeout(Duration::from_secs_f64(timeout_s))? else {
                    break;
                };
                let h = *s.header();
                m.add(
                    monotonic_ns(),
                    h.host_ns,
                    s.data().len(),
                    (h.width, h.height),
                );
            }
            m.print(sub.lost());
        }
        Mode::Zpub {
            connect,
            size,
            rate,
            seconds,
        } => {
            let session = open(&[
                ("connect/endpoints", &format!("[\"{connect}\"]")),
                ("listen/endpoints", "[]"),
            ])?;
            let publisher = session
                .declare_publisher(KEY)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            while !publisher
                .matching_status()
                .wait()
                .is_ok_and(|m| m.matching())
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            let mut data = vec![0u8; size.max(16)];
            let t0 = Instant::now();
            let period = (rate > 0.0).then(|| Duration::from_secs_f64(1.0 / rate));
            let mut seq = 0u64;
            while t0.elapsed().as_secs_f64() < seconds {
                if let Some(p) = period {
                    let due = t0 + p * u32::try_from(seq).unwrap_or(u32::MAX);
                    if let Some(wait) = due.checked_duration_since(Instant::now()) {
                        std::thread::sleep(wait);
                    }
                }
                data[..8].copy_from_slice(&monotonic_ns().to_le_bytes());
                data[8..16].copy_from_slice(&seq.to_le_bytes());
                publisher
                    .put(data.clone())
                    .wait()
                    .map_err(|e| anyhow::anyhow!("{e}"))?;
                seq += 1;
            }
            println!(
                "{}",
                json!({"published": seq, "seconds": t0.elapsed().as_secs_f64()})
            );
        }
        Mode::Zsub {
            listen,
            count,
            timeout_s,
        } => {
            let session = open(&[("listen/endpoints", &format!("[\"{listen}\"]"))])?;
            let sub = session
                .declare_subscriber(KEY)
                .with(zenoh::handlers::FifoChannel::new(1024))
                .wait()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut m = Measure::new(count);
            let mut last_seq = None;
            let mut lost = 0;
            while m.lat_us.len() < count as usize {
                let Ok(Some(s)) = sub.recv_timeout(Duration::from_secs_f64(timeout_s)) else {
                    break;
                };
                let b = s.payload().to_bytes();
                let sent = u64::from_le_bytes(b[..8].try_into().context("short")?);
                let seq = u64::from_le_bytes(b[8..16].try_into().context("short")?);
                if let Some(l) = last_seq
                    && seq > l + 1
                {
                    lost += seq - l - 1;
                }
                last_seq = Some(seq);
                m.add(monotonic_ns(), sent, b.len(), (b.len() as u32, 1));
            }
            m.print(lost);
        }
    }
    Ok(())
}

fn open(keys: &[(&str, &str)]) -> anyhow::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for (k, v) in keys {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
    }
    zenoh::open(c).wait().map_err(|e| anyhow::anyhow!("{e}"))
}

struct Measure {
    lat_us: Vec<f64>,
    bytes: u64,
    first: Option<Instant>,
    last: Instant,
    size: (u32, u32),
    payload: usize,
}

impl Measure {
    fn new(count: u64) -> Measure {
        Measure {
            lat_us: Vec::with_capacity(count as usize),
            bytes: 0,
            first: None,
            last: Instant::now(),
            size: (0, 0),
            payload: 0,
        }
    }

    fn add(&mut self, now_ns: u64, sent_ns: u64, len: usize, size: (u32, u32)) {
        let now = Instant::now();
        if self.first.is_none() {
            self.first = Some(now);
        } else {
            self.bytes += len as u64;
        }
        self.last = now;
        self.lat_us
            .push(now_ns.saturating_sub(sent_ns) as f64 / 1000.0);
        self.size = size;
        self.payload = len;
    }

    fn print(mut self, lost: u64) {
        self.lat_us.sort_by(f64::total_cmp);
        let q = |p: f64| {
            if self.lat_us.is_empty() {
                return f64::NAN;
            }
            let rank = (p * self.lat_us.len() as f64).ceil() as usize;
            self.lat_us[rank.clamp(1, self.lat_us.len()) - 1]
        };
        let secs = self.first.map_or(0.0, |f| (self.last - f).as_secs_f64());
        println!(
            "{}",
            json!({
                "n": self.lat_us.len(), "lost": lost, "p50_us": q(0.5), "p99_us": q(0.99),
                "max_us": self.lat_us.last(), "mb_s": if secs > 0.0 { self.bytes as f64 / secs / 1e6 } else { 0.0 },
                "rate_hz": if secs > 0.0 { (self.lat_us.len().saturating_sub(1)) as f64 / secs } else { 0.0 },
                "width": self.size.0, "height": self.size.1, "payload": self.payload,
            })
        );
    }
}
