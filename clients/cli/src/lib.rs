//! The panoptes command-line client (`panoptes`), as a library so that its argument parsing
//! and conversions are testable.
//!
//! ```
//! use clap::Parser;
//! use panoptes_cli::{Cli, Command};
//! let cli = Cli::try_parse_from(["panoptes", "--json", "echo", "pano/frames", "--count", "3"]).unwrap();
//! assert!(cli.json);
//! assert!(matches!(cli.command, Command::Echo { count: 3, .. }));
//! ```

pub mod commands;
pub mod image;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

/// Command-line client of the panoptes daemon.
#[derive(Debug, Parser)]
#[command(name = "panoptes", version, about)]
pub struct Cli {
    /// Print one JSON object per line.
    #[arg(long, global = true)]
    pub json: bool,
    /// How long to wait for services and data, seconds.
    #[arg(long, global = true, default_value_t = 5.0, value_name = "S")]
    pub timeout_s: f64,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the panoptes services of the domain.
    List,
    /// Show the daemon's status: sources, plugins, rates, drops, subscribers.
    Status,
    /// Print received headers.
    Echo {
        /// Service name: `panoptes/<node>/<stream>` or `<node>/<stream>`.
        service: String,
        /// How many samples to print.
        #[arg(long, short = 'n', default_value_t = 10)]
        count: u64,
        /// Check payloads against the deterministic test pattern (frames flagged TEST_PATTERN,
        /// events with `--period-us`); exits 1 on mismatches.
        #[arg(long)]
        verify_pattern: bool,
        /// Packet period of the event test pattern, microseconds.
        #[arg(long, default_value_t = 1000)]
        period_us: u64,
    },
    /// Measure publish (header host_ns) to receive latency.
    Latency {
        /// Service name.
        service: String,
        /// How many samples to measure.
        #[arg(long, short = 'n', default_value_t = 100)]
        count: u64,
    },
    /// Save one frame, or the events of a time window, as PNG.
    Snapshot {
        /// Service name (frames or events).
        service: String,
        /// Output PNG file.
        #[arg(long, short = 'o')]
        out: PathBuf,
        /// For events: the time window to render, microseconds.
        #[arg(long, default_value_t = 33_333)]
        window_us: u64,
    },
}

/// Runs the CLI; the exit code to use.
#[must_use]
pub fn run(cli: &Cli) -> i32 {
    match commands::run(cli) {
        Ok(code) => code,
        Err(e) => {
            if let Some(panoptes_client::ClientError::Recv(
                panoptes_client::RecvError::Interrupted,
            )) = e.downcast_ref::<panoptes_client::ClientError>()
            {
                return 130;
            }
            if let Some(panoptes_client::RecvError::Interrupted) =
                e.downcast_ref::<panoptes_client::RecvError>()
            {
                return 130;
            }
            eprintln!("panoptes: error: {e:#}");
            1
        }
    }
}
