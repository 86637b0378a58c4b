//! `panoptes-bridge`: exports local panoptes services to Zenoh and imports remote ones.
//!
//! `panoptes-bridge --config FILE` runs; `--check-config FILE` validates (exit 0) or prints
//! `FILE:LINE:COLUMN: key: reason` and exits 78, as `panoptesd --check-config` does.
//! SIGTERM / SIGINT stop it cleanly (exit 0).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Parser;
use panoptes_bridge::{Bridge, config};

/// Exit code of a bad configuration (EX_CONFIG), as the daemon's.
const EX_CONFIG: i32 = 78;

/// Bridge panoptes streams to other hosts over Zenoh.
#[derive(Debug, Parser)]
#[command(name = "panoptes-bridge", version, about)]
struct Args {
    /// Run this configuration.
    #[arg(long, value_name = "FILE", conflicts_with = "check_config")]
    config: Option<PathBuf>,
    /// Validate FILE and exit: 0 when valid, 78 with FILE:LINE:COLUMN: key: reason otherwise.
    #[arg(long, value_name = "FILE")]
    check_config: Option<PathBuf>,
    /// Print the counters as one JSON object per line on stdout every `stats_interval_s`.
    #[arg(long)]
    json: bool,
}

fn main() {
    std::process::exit(match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("panoptes-bridge: {e:#}");
            1
        }
    });
}

fn run() -> anyhow::Result<i32> {
    let args = Args::parse();
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .init();
    if let Some(path) = &args.check_config {
        return Ok(match config::from_file(path) {
            Ok(c) => {
                for w in &c.warnings {
                    eprintln!("warning: {w}");
                }
                0
            }
            Err(e) => {
                eprintln!("{e}");
                EX_CONFIG
            }
        });
    }
    let Some(path) = &args.config else {
        anyhow::bail!("--config FILE (or --check-config FILE) is required");
    };
    let cfg = match config::from_file(path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{e}");
            return Ok(EX_CONFIG);
        }
    };
    for w in &cfg.warnings {
        tracing::warn!("{w}");
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let interval = cfg.stats_interval;
    tracing::info!(mode = %cfg.mode, listen = ?cfg.listen, connect = ?cfg.connect,
        exports = cfg.exports.len(), imports = cfg.imports.len(), "starting");
    let bridge = Bridge::start(cfg, Arc::clone(&stop))?;
    tracing::info!(zid = %bridge.zid(), "running");
    let t0 = Instant::now();
    let mut next = t0 + interval;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        if Instant::now() < next {
            continue;
        }
        next += interval;
        let mut stats = bridge.stats_json();
        if let serde_json::Value::Object(map) = &mut stats {
            map.insert("t_s".into(), t0.elapsed().as_secs_f64().into());
        }
        if args.json {
            println!("{stats}");
        } else {
            tracing::info!("stats {stats}");
        }
    }
    tracing::info!("stopping");
    bridge.join();
    Ok(0)
}
