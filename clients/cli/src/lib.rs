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

pub mod bev;
pub mod commands;
pub mod devices;
pub mod events;
pub mod image;
pub mod optics;
pub mod record;
pub mod simd;
pub mod view;

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use panoptes_optics::View;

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
    /// List the cameras attached to this machine: USB event and panoramic cameras panoptes
    /// drives (by vendor and product id) and video4linux devices (no daemon needed). An empty
    /// list when there are none or the machine has no USB.
    Devices {
        /// Also open each EVK4 that is free (not held by `panoptesd`) and print its current
        /// bias register values (for a camera the daemon holds: `panoptes set SOURCE
        /// bias_file_save FILE.bias`).
        #[arg(long)]
        biases: bool,
    },
    /// Show the daemon's status: sources, plugins, rates, drops, subscribers.
    Status,
    /// Show this CPU, the SIMD levels it has, the one `PANOPTES_SIMD` selects (`native`,
    /// `avx512`, `avx2`, `neon`, `scalar`) and the level of every dispatched kernel (no
    /// daemon needed).
    Simd,
    /// Change a runtime parameter of a running source or plugin (a bias, the ROI, rate
    /// control, a view's angles ...). Only what changed is written to the device; the change
    /// lasts until the daemon stops or a reload changes that node's configuration. Prints
    /// what the daemon did; exits 1 with its reason when it refuses.
    Set {
        /// The source or plugin name (as in the configuration and `panoptes status`).
        source: String,
        /// The parameter, for example `bias_diff_on`, `roi`, `erc_rate_mev_s`, `yaw_deg`.
        key: String,
        /// The new value.
        value: String,
    },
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
        /// Scheduling and CPUs of the receiving thread (`--sched`, `--cpus`).
        #[command(flatten)]
        sched: SchedArgs,
    },
    /// Measure publish (header host_ns) to receive latency, and USB arrival (header
    /// arrival_ns) to receive where the headers carry it.
    Latency {
        /// Service name.
        service: String,
        /// How many samples to measure.
        #[arg(long, short = 'n', default_value_t = 100)]
        count: u64,
        /// Scheduling and CPUs of the receiving thread (`--sched`, `--cpus`).
        #[command(flatten)]
        sched: SchedArgs,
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
    /// Record streams to a file until Ctrl-C / SIGTERM or `--duration-s`. `.mcap`: any number
    /// of services of any stream (or `--all`) as ROS 2 messages; `.aedat4`: several services of
    /// events, frames, IMU and triggers (one stream each, as DV writes them) or one events
    /// stream; `.raw` (EVT 3.0 by default), `.dat`, `.csv`, `.npy`: one events stream.
    Record {
        /// The services (`node/stream` or full names), then the output file, always last.
        #[arg(required = true, num_args = 1.., value_name = "SERVICE... OUT")]
        args: Vec<String>,
        /// Record every data service of the domain (give only the output).
        #[arg(long)]
        all: bool,
        /// Stop after this many seconds (default: until Ctrl-C / SIGTERM).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Word format of a `.raw` output.
        #[arg(long, value_enum, default_value_t = RawFormat::Evt3)]
        format: RawFormat,
        /// Chunk compression of a `.mcap` output.
        #[arg(long, value_enum, default_value_t = record::mcap::McapCompression::Zstd)]
        compression: record::mcap::McapCompression,
        /// Compression level of a `.mcap` output: 1 (the default) is zstd's fastest positive
        /// level, about twice zstd 3's speed for 4 % more bytes on 4K frames; 0 is the
        /// library's default (zstd 3).
        #[arg(long, default_value_t = 1)]
        compression_level: u32,
        /// zstd worker threads of a `.mcap` output (0: compress on the writer thread).
        #[arg(long, default_value_t = 2)]
        compression_threads: u32,
        /// Target chunk size of a `.mcap` output, KiB (a larger message is a chunk of its own).
        #[arg(long, default_value_t = 1024)]
        chunk_kib: u64,
        /// Scheduling and CPUs of the receiving thread (`--sched`, `--cpus`).
        #[command(flatten)]
        sched: SchedArgs,
    },
    /// Serve live streams to Foxglove over the Foxglove WebSocket protocol (`--foxglove`), as
    /// the ROS 2 messages the MCAP recorder writes; prints the ws:// URL to open, stops on
    /// Ctrl-C / SIGTERM.
    View(view::ViewArgs),
    /// Work on event files offline (no daemon needed).
    Events {
        /// What to do.
        #[command(subcommand)]
        command: EventsCommand,
    },
    /// Bird's-eye views from a surround rig offline: compose, lookup maps, extrinsic
    /// calibration, simulated views (no daemon needed).
    Bev(BevArgs),
    /// Camera models offline: lookup maps for views, projection of points (no daemon needed).
    Optics {
        /// What to do.
        #[command(subcommand)]
        command: OpticsCommand,
    },
    /// Unwarp a PNG/JPEG/PPM/PGM image into a view (no daemon needed). The output format
    /// follows the extension (`.png`, `.jpg`/`.jpeg`, `.ppm`/`.pgm`); grey input stays grey,
    /// RGBA keeps its alpha (except in JPEG).
    Dewarp {
        /// Calibration file (own TOML, Kalibr YAML, Basalt JSON, OpenCV YAML/JSON, OCamCalib txt).
        #[arg(long)]
        calib: PathBuf,
        /// The view: `pinhole:fx=..,fy=..,cx=..,cy=..,width=..,height=..[,yaw=..,pitch=..,roll=..]`
        /// (degrees) or `equirect:width=..,height=..`, in the calibration's reference frame.
        #[arg(long)]
        view: View,
        /// Input image; its size must be the calibration's resolution.
        #[arg(long = "in", value_name = "IMG")]
        input: PathBuf,
        /// Output image.
        #[arg(long, value_name = "IMG")]
        out: PathBuf,
        /// Camera of a multi-camera calibration (default: the first).
        #[arg(long)]
        camera: Option<String>,
        /// JPEG output quality (1..=100).
        #[arg(long, default_value_t = 90, value_parser = clap::value_parser!(u8).range(1..=100))]
        quality: u8,
        /// Border colour where nothing maps, `R,G,B[,A]` (default black, transparent for RGBA).
        #[arg(long)]
        border: Option<String>,
    },
}

/// `panoptes bev ...`: `--rig FILE --in A,B,C,D --out BEV.png`, `--rig FILE --map-out DIR`, or
/// a subcommand.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BevArgs {
    /// What to do besides composing or writing maps.
    #[command(subcommand)]
    pub command: Option<BevCommand>,
    /// The rig file (cameras, poses, ground plane, BEV grid, footprint).
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// One image per rig camera, in the rig's camera order, comma separated.
    #[arg(long = "in", value_delimiter = ',')]
    pub inputs: Vec<PathBuf>,
    /// The BEV image to write (PNG).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write `<camera>_map.npy` (float32 (H, W, 2)) and `<camera>_weight.npy` (float32 (H, W))
    /// into this directory.
    #[arg(long)]
    pub map_out: Option<PathBuf>,
    /// Compose without the photometric gain balance.
    #[arg(long)]
    pub no_gain: bool,
}

/// `panoptes bev <subcommand>`.
#[derive(Debug, Subcommand)]
pub enum BevCommand {
    /// Estimate camera poses from ground-point correspondences and write the rig file.
    Calibrate {
        /// The rig file: intrinsics (and optionally prior poses).
        #[arg(long)]
        rig: PathBuf,
        /// Correspondences, CSV lines `camera,u_px,v_px,x_m,y_m` (header and `#` lines skipped).
        #[arg(long)]
        points: PathBuf,
        /// The rig file to write (the input rig with the estimated poses).
        #[arg(long)]
        out: PathBuf,
        /// Also start from the rig's poses (besides the homography initialisation).
        #[arg(long)]
        prior: bool,
    },
    /// Render the sim-surround cameras of a rig (`<camera>.png`) and the exact BEV (`truth.png`).
    Simulate {
        /// The rig file.
        #[arg(long)]
        rig: PathBuf,
        /// Output directory.
        #[arg(long)]
        out_dir: PathBuf,
        /// Sensor time, microseconds (the vehicle's position).
        #[arg(long, default_value_t = 0)]
        t_us: i64,
        /// Per camera exposure factors, comma separated (default 1).
        #[arg(long, value_delimiter = ',')]
        gains: Vec<f32>,
    },
}

/// `panoptes optics ...`.
#[derive(Debug, Subcommand)]
pub enum OpticsCommand {
    /// Write the lookup map of a view: float32 (H, W, 2) `.npy`, for each output pixel the
    /// (x, y) source pixel (OpenCV convention, pixel centres at integers), NaN where nothing maps.
    Map {
        /// Calibration file.
        #[arg(long)]
        calib: PathBuf,
        /// The view (see `panoptes dewarp --help`).
        #[arg(long)]
        view: View,
        /// Output `.npy` file.
        #[arg(long)]
        out: PathBuf,
        /// Camera of a multi-camera calibration (default: the first).
        #[arg(long)]
        camera: Option<String>,
        /// Keep sources that fall off the sensor (as cv2.fisheye.initUndistortRectifyMap does);
        /// by default they are NaN.
        #[arg(long)]
        no_clip: bool,
    },
    /// Project camera-frame points: (N, 3) float64 or float32 `.npy` in, (N, 2) float64 pixels
    /// out, NaN where a point is not visible.
    Project {
        /// Calibration file.
        #[arg(long)]
        calib: PathBuf,
        /// Input `.npy`, shape (N, 3), camera frame (x right, y down, z forward).
        #[arg(long)]
        points: PathBuf,
        /// Output `.npy`, shape (N, 2).
        #[arg(long)]
        out: PathBuf,
        /// Camera of a multi-camera calibration (default: the first).
        #[arg(long)]
        camera: Option<String>,
    },
    /// Write a SLAM system's camera settings: an ORB-SLAM3 settings file (`File.version:
    /// "1.0"`, monocular or, with two cameras, stereo) or a stella_vslam configuration, for the
    /// raw camera or for a view (a dewarp / panorama plugin's output); optionally the mask PNG
    /// of what the view sees.
    Export {
        /// Calibration file (own TOML, Kalibr YAML, Basalt JSON, OpenCV YAML/JSON, OCamCalib txt).
        #[arg(long)]
        calib: PathBuf,
        /// Camera of the calibration (default: the first); give it twice for an ORB-SLAM3
        /// stereo pair (the first is Camera1) or for the cameras of an equirect panorama.
        #[arg(long)]
        camera: Vec<String>,
        /// The SLAM system.
        #[arg(long, value_enum)]
        format: SlamFormat,
        /// Output settings file (YAML).
        #[arg(long)]
        out: PathBuf,
        /// The view the SLAM system is fed: `pinhole:...` (a dewarp plugin's output: ideal
        /// pinhole, no distortion) or `equirect:width=..,height=..` (stella_vslam's
        /// equirectangular model); without it, the raw camera images.
        #[arg(long)]
        view: Option<View>,
        /// Frame rate written to the file, frames per second.
        #[arg(long, default_value_t = 30)]
        fps: u32,
        /// The frames are BGR (default RGB, as panoptes publishes).
        #[arg(long)]
        bgr: bool,
        /// Also write an 8-bit mask PNG (stella_vslam's `--mask`): 255 where the view (or the
        /// camera) sees through a selected camera, 0 where nothing maps (the camera body, the
        /// blind region).
        #[arg(long, value_name = "MASK.png")]
        mask: Option<PathBuf>,
    },
}

/// SLAM systems `panoptes optics export` writes settings for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SlamFormat {
    /// ORB-SLAM3 settings (`%YAML:1.0`, `File.version: "1.0"`), read with OpenCV's FileStorage.
    Orbslam3,
    /// stella_vslam (OpenVSLAM) configuration YAML.
    Stella,
}

/// `panoptes events ...`.
#[derive(Debug, Subcommand)]
pub enum EventsCommand {
    /// Summarise an event file: format, geometry, count, first and last timestamps, exact sums.
    Info {
        /// The file: `.raw` (EVT 2.0/2.1/3.0), `.aedat4`, `.dat`, `.csv`, `.npy`, `.mcap` (an
        /// EventPacket topic's events).
        file: PathBuf,
        /// MCAP input: the `event_camera_msgs/msg/EventPacket` topic to read (default: the
        /// file's only one; an error lists them when it has several).
        #[arg(long)]
        topic: Option<String>,
    },
    /// Convert an event file; formats follow the extensions.
    Convert {
        /// Input file (`.mcap`: an EventPacket topic's events).
        input: PathBuf,
        /// Output file (`.raw`, `.aedat4`, `.dat`, `.csv`, `.npy`).
        output: PathBuf,
        /// MCAP input: the `event_camera_msgs/msg/EventPacket` topic to read (default: the
        /// file's only one; an error lists them when it has several).
        #[arg(long)]
        topic: Option<String>,

        /// Word format of a `.raw` output.
        #[arg(long, value_enum, default_value_t = RawFormat::Evt3)]
        format: RawFormat,
        /// Sensor width when the input does not declare it (CSV without header, npy).
        #[arg(long)]
        width: Option<u32>,
        /// Sensor height when the input does not declare it.
        #[arg(long)]
        height: Option<u32>,
    },
    /// Render the events of a window as an array (`.npy`): histogram (2, H, W) u32 counts
    /// [OFF, ON]; voxel (bins, H, W) f32; timesurface (2, H, W) f32 [OFF, ON]; accumulator
    /// (H, W) f32.
    Render {
        /// Input file (`.mcap`: an EventPacket topic's events).
        input: PathBuf,
        /// MCAP input: the `event_camera_msgs/msg/EventPacket` topic to read (default: the
        /// file's only one; an error lists them when it has several).
        #[arg(long)]
        topic: Option<String>,

        /// The representation.
        #[arg(long = "repr", value_enum)]
        repr: ReprKind,
        /// Output `.npy` file.
        #[arg(long)]
        out: PathBuf,
        /// Window start, microseconds (inclusive; default: the first event).
        #[arg(long)]
        start_us: Option<i64>,
        /// Window end, microseconds (exclusive; default: after the last event). Also the time
        /// surface's reference time (default: the last event's time).
        #[arg(long)]
        end_us: Option<i64>,
        /// Voxel bins.
        #[arg(long, default_value_t = 5)]
        bins: u32,
        /// Voxel time normalisation: `e2vid` ((bins - 1) * ...) or `tonic` (bins * ...).
        #[arg(long, default_value = "e2vid")]
        norm: String,
        /// Time-surface decay constant, microseconds.
        #[arg(long, default_value_t = 50_000.0)]
        tau_us: f64,
        /// Accumulator decay: `exponential`, `linear`, `step` or `none`.
        #[arg(long, default_value = "exponential")]
        decay: String,
        /// Accumulator decay parameter (tau in us for exponential, slope per us for linear).
        #[arg(long, default_value_t = 1.0e6)]
        decay_param: f64,
        /// Accumulator contribution per event.
        #[arg(long, default_value_t = 0.15)]
        contribution: f32,
        /// Sensor width when the input does not declare it.
        #[arg(long)]
        width: Option<u32>,
        /// Sensor height when the input does not declare it.
        #[arg(long)]
        height: Option<u32>,
    },
    /// Remove background-activity noise (dv-processing's BackgroundActivityNoiseFilter, event
    /// for event) and write the kept events; formats follow the extensions.
    Filter {
        /// Input file (`.mcap`: an EventPacket topic's events).
        input: PathBuf,
        /// MCAP input: the `event_camera_msgs/msg/EventPacket` topic to read (default: the
        /// file's only one; an error lists them when it has several).
        #[arg(long)]
        topic: Option<String>,

        /// Output file.
        output: PathBuf,
        /// Support window: an event is kept when a neighbour fired less than this long before.
        #[arg(long = "baf-us")]
        baf_us: i64,
        /// Word format of a `.raw` output.
        #[arg(long, value_enum, default_value_t = RawFormat::Evt3)]
        format: RawFormat,
        /// Sensor width when the input does not declare it.
        #[arg(long)]
        width: Option<u32>,
        /// Sensor height when the input does not declare it.
        #[arg(long)]
        height: Option<u32>,
    },
}

/// Event representations `panoptes events render` makes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReprKind {
    /// (2, H, W) u32 counts [OFF, ON].
    Histogram,
    /// (bins, H, W) f32 voxel grid (Zhu et al. 2019).
    Voxel,
    /// (2, H, W) f32 time surface [OFF, ON].
    Timesurface,
    /// (H, W) f32 dv-processing accumulator potentials.
    Accumulator,
}

/// Word formats of Prophesee RAW output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RawFormat {
    /// EVT 2.0 (32-bit words).
    Evt2,
    /// EVT 2.1 (64-bit words).
    Evt21,
    /// EVT 3.0 (16-bit words, vectorised).
    Evt3,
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

/// `--sched` / `--cpus`: the receiving thread's scheduling (`panoptes_client::sched`).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SchedArgs {
    /// Scheduling policy of the receiving thread: `fifo:N`, `rr:N` (real time, N 1..=99;
    /// needs CAP_SYS_NICE or RLIMIT_RTPRIO), `other`, `nice:N`, `batch`, `idle`.
    #[arg(long, value_name = "POLICY", value_parser = parse_sched)]
    pub sched: Option<panoptes_client::sched::SchedPolicy>,
    /// CPUs the receiving thread may run on: `1`, `0,1`, `0-3`.
    #[arg(long, value_name = "LIST", value_parser = parse_cpu_list)]
    pub cpus: Option<CpuList>,
}

/// A CPU list as `--cpus` takes it (one value, not repeated).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CpuList(pub Vec<usize>);

fn parse_sched(s: &str) -> Result<panoptes_client::sched::SchedPolicy, String> {
    s.parse()
        .map_err(|e: panoptes_client::sched::SchedParseError| e.to_string())
}

fn parse_cpu_list(s: &str) -> Result<CpuList, String> {
    panoptes_client::sched::parse_cpus(s)
        .map(CpuList)
        .map_err(|e| e.to_string())
}

impl SchedArgs {
    /// Applies the policy and CPUs to the calling thread (an error says which and why).
    ///
    /// # Errors
    /// The policy or CPU list could not be applied (for example no permission for `fifo`).
    pub fn apply(&self) -> Result<(), panoptes_client::sched::SchedError> {
        let tid = panoptes_client::sched::current_tid();
        if let Some(policy) = self.sched {
            panoptes_client::sched::apply_policy(tid, policy)?;
        }
        if let Some(CpuList(cpus)) = &self.cpus {
            panoptes_client::sched::apply_cpus_to(tid, cpus)?;
        }
        Ok(())
    }
}
