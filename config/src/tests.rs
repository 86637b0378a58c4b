//! Crate-level tests: the shipped files parse; every invalid configuration gives its exact
//! message.

use std::path::Path;

use panoptes_proto::Stream;

use crate::*;

fn examples_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples")
}

/// Invalid configurations and the exact first error each gives, as `test.toml`.
/// Add a line here for every new rule.
const INVALID: &[(&str, &str)] = &[
    // Top level.
    (
        "bogus = 1\n",
        "test.toml:1:1: bogus: unknown top-level key `bogus`; expected one of: daemon, source, plugin",
    ),
    (
        "[sources]\nname = \"pano\"\n",
        "test.toml:1:2: sources: unknown top-level key `sources`; expected one of: daemon, source, plugin",
    ),
    (
        "daemon = 1\n",
        "test.toml:1:10: daemon: expected a table ([daemon]), found integer",
    ),
    (
        "[source]\nname = \"pano\"\n",
        "test.toml:1:1: source: expected an array of tables: write [[source]], not [source]",
    ),
    (
        "source = [1]\n",
        "test.toml:1:11: source[0]: expected a table, found integer",
    ),
    // [daemon].
    (
        "[daemon]\nlevel = \"debug\"\n",
        "test.toml:2:1: daemon.level: unknown key `level`; expected one of: status_interval_ms, stats_log_interval_s, log, stall_timeout_ms, lock_memory",
    ),
    (
        "[daemon]\nstatus_interval_ms = 10\n",
        "test.toml:2:22: daemon.status_interval_ms: must be between 50 and 60000 (got 10)",
    ),
    (
        "[daemon]\nstats_log_interval_s = 3601\n",
        "test.toml:2:24: daemon.stats_log_interval_s: must be between 0 and 3600 (got 3601)",
    ),
    (
        "[daemon]\nlog = 5\n",
        "test.toml:2:7: daemon.log: invalid type: integer `5`, expected a string",
    ),
    // replay.
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\n",
        "test.toml:1:1: source[0].path: the recording to play is required (path = \"FILE\")",
    ),
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\npath = \"a.raw\"\nspeed = 5000.0\n",
        "test.toml:5:9: source[0].speed: must be between 0.01 and 1000 (got 5000)",
    ),
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\npath = \"a.raw\"\ntopics = [\"/a\"]\n",
        "test.toml:5:10: source[0].topics: only MCAP recordings (path = \"FILE.mcap\") have topics",
    ),
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\npath = \"a.mcap\"\ntopics = [\"events\"]\n",
        "test.toml:5:10: source[0].topics: `events` is not a topic name (topics start with `/`)",
    ),
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\npath = \"a.mcap\"\ntopics = [\"/a\", \"/a\"]\n",
        "test.toml:5:10: source[0].topics: `/a` is named twice (entry 1)",
    ),
    (
        "[[source]]\nname = \"r\"\nkind = \"replay\"\npath = \"a.mcap\"\ntopics = \"/a\"\n",
        "test.toml:5:10: source[0].topics: invalid type: string \"/a\", expected a sequence",
    ),
    // test-frames.
    (
        "[[source]]\nname = \"t\"\nkind = \"test-frames\"\nwidth = 16384\nheight = 16384\nformat = \"rgb8\"\n",
        "test.toml:4:9: source[0].width: a 16384x16384 frame is 805306368 bytes, more than the 268435456 allowed",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"test-frames\"\nformat = \"yuv\"\n",
        "test.toml:4:10: source[0].format: unknown variant `yuv`, expected `gray8` or `rgb8`",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"test-frames\"\nfps = 0.0\n",
        "test.toml:4:7: source[0].fps: must be between 0.1 and 1000 (got 0)",
    ),
    // Shared keys of sources and plugins.
    (
        "[[source]]\nkind = \"sim-panoramic\"\n",
        "test.toml:1:1: source[0]: missing key `name`",
    ),
    (
        "[[source]]\nname = \"pano\"\n",
        "test.toml:1:1: source[0]: missing key `kind` (one of: sim-panoramic, sim-events, test-frames, replay, davis346, evk4, uvc, v4l2, sim-surround)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"webcam\"\n",
        "test.toml:3:8: source[0].kind: unknown source kind `webcam`; known source kinds: sim-panoramic, sim-events, test-frames, replay, davis346, evk4, uvc, v4l2, sim-surround",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"downscale\"\n",
        "test.toml:3:8: source[0].kind: unknown source kind `downscale` (`downscale` is a plugin kind: declare it under [[plugin]]); known source kinds: sim-panoramic, sim-events, test-frames, replay, davis346, evk4, uvc, v4l2, sim-surround",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = 3\n",
        "test.toml:3:8: source[0].kind: expected a string, found integer",
    ),
    (
        "[[source]]\nname = 7\nkind = \"sim-panoramic\"\n",
        "test.toml:2:8: source[0].name: invalid type: integer `7`, expected a string",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nenabled = \"yes\"\n",
        "test.toml:4:11: source[0].enabled: invalid type: string \"yes\", expected a boolean",
    ),
    (
        "[[source]]\nname = \"Pano\"\nkind = \"sim-panoramic\"\n",
        "test.toml:2:8: source[0].name: invalid name \"Pano\": must match [a-z0-9][a-z0-9_-]{0,62} (lowercase letters, digits, `_`, `-`; at most 63 characters)",
    ),
    (
        "[[source]]\nname = \"daemon\"\nkind = \"sim-panoramic\"\n",
        "test.toml:2:8: source[0].name: the name `daemon` is reserved for the daemon's own services",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[source]]\nname = \"pano\"\nkind = \"sim-events\"\n",
        "test.toml:5:8: source[1].name: duplicate name `pano`: already used by source[0] (names are unique across sources and plugins)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"pano\"\nkind = \"downscale\"\ninput = \"pano\"\n",
        "test.toml:5:8: plugin[0].name: duplicate name `pano`: already used by source[0] (names are unique across sources and plugins)",
    ),
    // Scheduling keys, common to every node.
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nsched = \"fifo:100\"\n",
        "test.toml:4:9: source[0].sched: the priority of `fifo` must be between 1 and 99 (got 100)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nsched = \"rr\"\n",
        "test.toml:4:9: source[0].sched: `rr` needs a priority: \"rr:N\" with N 1..=99",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\ncpus = [3, 3]\n",
        "test.toml:4:8: source[0].cpus: CPU 3 is listed twice",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"f\"\ninput = \"dvs\"\nkind = \"event-frame\"\nsched = \"nice:20\"\ncpus = [-1]\n",
        "test.toml:8:9: plugin[0].sched: the nice value must be between -20 and 19 (got 20)",
    ),
    (
        "[daemon]\nlock_memory = 1\n",
        "test.toml:2:15: daemon.lock_memory: invalid type: integer `1`, expected a boolean",
    ),
    // Kind-specific keys.
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfsp = 30\n",
        "test.toml:4:1: source[0].fsp: unknown key `fsp`; expected one of: name, kind, enabled, qos, sched, cpus, width, height, fps, fov_deg, seed, pattern, lens",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\ninput = \"dvs\"\n",
        "test.toml:4:1: source[0].input: unknown key `input`; expected one of: name, kind, enabled, qos, sched, cpus, width, height, fps, fov_deg, seed, pattern, lens",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfps = \"fast\"\n",
        "test.toml:4:7: source[0].fps: invalid type: string \"fast\", expected f64",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfov_deg = 300\n",
        "test.toml:4:11: source[0].fov_deg: must be between 90 and 250 (got 300)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nwidth = 1000\nheight = 512\n",
        "test.toml:4:9: source[0].width: must equal 2 * height = 1024 for two side-by-side fisheye images (got 1000)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nwidth = 1025\nheight = 512\n",
        "test.toml:4:9: source[0].width: must be even (got 1025)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nheight = 1000\n",
        "test.toml:4:10: source[0].height: must equal width / 2 = 1920 for two side-by-side fisheye images (got 1000)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\npattern = \"stripes\"\n",
        "test.toml:4:11: source[0].pattern: unknown variant `stripes`, expected `scene` or `test`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nseed = -1\n",
        "test.toml:4:8: source[0].seed: invalid value: integer `-1`, expected u64",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nwidth = 0\n",
        "test.toml:4:9: source[0].width: must be between 1 and 4096 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nwidth = 70000\n",
        "test.toml:4:9: source[0].width: invalid value: integer `70000`, expected u16",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nrate_mev_s = 100\n",
        "test.toml:4:14: source[0].rate_mev_s: must be between 0.1 and 50 (got 100)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nmax_packet_events = 20000000\n",
        "test.toml:4:21: source[0].max_packet_events: must be between 1 and 16777216 (got 20000000)",
    ),
    // Plugins.
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\n",
        "test.toml:4:1: plugin[0]: missing key `input` (the name of the source or plugin to read)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"panorama\"\n",
        "test.toml:7:9: plugin[0].input: no source or plugin is named `panorama` (defined: pano)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"dvs\"\n",
        "test.toml:7:9: plugin[0].input: input `dvs` (sim-events) produces events, but `downscale` needs frames",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"image\"\nkind = \"event-frame\"\ninput = \"pano\"\n",
        "test.toml:7:9: plugin[0].input: input `pano` (sim-panoramic) produces frames, but `event-frame` needs events",
    ),
    (
        "[[plugin]]\nname = \"loop\"\nkind = \"downscale\"\ninput = \"loop\"\n",
        "test.toml:4:9: plugin[0].input: plugin `loop` cannot read its own output",
    ),
    (
        "[[plugin]]\nname = \"a\"\nkind = \"downscale\"\ninput = \"b\"\n[[plugin]]\nname = \"b\"\nkind = \"downscale\"\ninput = \"a\"\n",
        "test.toml:4:9: plugin[0].input: input cycle: a -> b -> a",
    ),
    (
        "[daemon]\nstall_timeout_ms = 100\n",
        "test.toml:2:20: daemon.stall_timeout_ms: must be between 500 and 600000 (got 100)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"f\"\nkind = \"fault-inject\"\ninput = \"pano\"\nstall_ms = 0\n",
        "test.toml:8:12: plugin[0].stall_ms: must be between 1 and 86400000 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"f\"\nkind = \"fault-inject\"\ninput = \"dvs\"\n",
        "test.toml:7:9: plugin[0].input: input `dvs` (sim-events) produces events, but `fault-inject` needs frames",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"pano\"\nfactor = 1\n",
        "test.toml:8:10: plugin[0].factor: must be between 2 and 16 (got 1)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"image\"\nkind = \"event-frame\"\ninput = \"dvs\"\nperiod_us = 50\n",
        "test.toml:8:13: plugin[0].period_us: must be between 100 and 10000000 (got 50)",
    ),
    (
        "[[plugin]]\nname = \"x\"\nkind = \"sim-events\"\ninput = \"y\"\n",
        "test.toml:3:8: plugin[0].kind: unknown plugin kind `sim-events` (`sim-events` is a source kind: declare it under [[source]]); known plugin kinds: downscale, event-frame, histogram, voxel, timesurface, accumulator, baf, activity, dewarp, equirect, dual-fisheye, event-remap, fault-inject, bev",
    ),
    // QoS.
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.events]\nbuffer = 4\n",
        "test.toml:4:13: source[0].qos.events: QoS for `events`, which kind `sim-panoramic` does not produce (it produces: frames)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.frames]\nbuffer = 0\n",
        "test.toml:5:10: source[0].qos.frames.buffer: must be between 1 and 1024 (got 0)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.frames]\nmax_subscribers = 65\n",
        "test.toml:5:19: source[0].qos.frames.max_subscribers: must be between 1 and 64 (got 65)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.frames]\noverflow = \"drop\"\n",
        "test.toml:5:12: source[0].qos.frames.overflow: unknown variant `drop`, expected `drop-oldest` or `drop-newest`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.video]\nbuffer = 4\n",
        "test.toml:4:13: source[0].qos.video: unknown stream `video`; expected one of: frames, events, raw, imu, triggers",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[source.qos.frames]\nsize = 4\n",
        "test.toml:5:1: source[0].qos.frames.size: unknown key `size`; expected one of: max_subscribers, buffer, history, max_loaned, overflow",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nqos = 5\n",
        "test.toml:4:7: source[0].qos: expected a table of per-stream QoS ([source.qos.frames], ...), found integer",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"pano\"\nqos = { events = { buffer = 2 } }\n",
        "test.toml:8:9: plugin[0].qos.events: QoS for `events`, which kind `downscale` does not produce (it produces: frames)",
    ),
    // Syntax.
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfps = 30 30\n",
        "test.toml:4:7: source[0].fps: string values must be quoted, expected literal string",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nname = \"again\"\n",
        "test.toml:4:1: source[0].name: duplicate key",
    ),
    (
        "[[source]\nname = \"pano\"\n",
        "test.toml:1:10: source[0]: unclosed array table, expected `]`",
    ),
    (
        "fps = \n",
        "test.toml:1:7: fps: string values must be quoted, expected literal string",
    ),
    (
        "[daemon]\nlog = \"info\"\nlog = \"debug\"\n",
        "test.toml:3:1: daemon.log: duplicate key",
    ),
    (
        "[daemon]\n[daemon]\n",
        "test.toml:2:2: daemon: duplicate key",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[source]\nname = \"dvs\"\n",
        "test.toml:4:10: source[1]: unclosed array table, expected `]`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nenabled = \"yes\"\n[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"pano\"\n",
        "test.toml:4:11: source[0].enabled: invalid type: string \"yes\", expected a boolean",
    ),
    (
        "[[plugin]]\nname = \"small\"\nkind = \"downscale\"\ninput = \"pano\"\n[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nwidth = \"big\"\n",
        "test.toml:8:9: source[0].width: invalid type: string \"big\", expected u32",
    ),
    (
        "key = \"unterminated\n",
        "test.toml:1:20: key: invalid basic string, expected `\"`",
    ),
    (
        "a = [1, 2\n",
        "test.toml:1:10: a: unclosed array, expected `]`",
    ),
    (
        "= 1\n",
        "test.toml:1:1: <toml>: unquoted keys cannot be empty, expected letters, numbers, `-`, `_`",
    ),
    // Inline tables and ordering.
    (
        "source = [{ name = \"pano\", kind = \"sim-panoramic\", fps = 0 }]\n",
        "test.toml:1:58: source[0].fps: must be between 0.1 and 240 (got 0)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\nfps = 0\n[daemon]\nstatus_interval_ms = 1\n",
        "test.toml:4:7: source[0].fps: must be between 0.1 and 240 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"timesurface\"\nperiod_us = 1000\nper_packet = true\n",
        "test.toml:9:14: plugin[0].per_packet: choose one output schedule: period_us, every_events or per_packet",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"histogram\"\nevery_events = 100\nper_packet = true\n",
        "test.toml:9:14: plugin[0].per_packet: choose one output schedule: period_us, every_events or per_packet",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"histogram\"\nperiod_us = 99\n",
        "test.toml:8:13: plugin[0].period_us: must be between 100 and 10000000 (got 99)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"voxel\"\nbins = 0\n",
        "test.toml:8:8: plugin[0].bins: must be between 1 and 64 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"voxel\"\nnorm = \"linear\"\n",
        "test.toml:8:8: plugin[0].norm: unknown variant `linear`, expected `e2vid` or `tonic`",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"voxel\"\nmax_window_events = 10\n",
        "test.toml:8:21: plugin[0].max_window_events: must be between 1024 and 16777216 (got 10)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"timesurface\"\ntau_us = 0\n",
        "test.toml:8:10: plugin[0].tau_us: must be between 1 and 3600000000 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"accumulator\"\ndecay = \"cubic\"\n",
        "test.toml:8:9: plugin[0].decay: unknown variant `cubic`, expected one of `none`, `linear`, `exponential`, `step`",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"accumulator\"\ndecay_param = -1.0\n",
        "test.toml:8:15: plugin[0].decay_param: must be a positive number (got -1)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"accumulator\"\nmin_potential = 2.0\n",
        "test.toml:8:17: plugin[0].min_potential: must not exceed max_potential (2 > 1)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"accumulator\"\nneutral_potential = 0.5\nmax_potential = 0.4\n",
        "test.toml:8:21: plugin[0].neutral_potential: must lie between min_potential and max_potential",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"baf\"\nduration_us = 0\n",
        "test.toml:8:15: plugin[0].duration_us: must be between 1 and 10000000 (got 0)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"baf\"\nperiod_us = 1000\n",
        "test.toml:8:1: plugin[0].period_us: unknown key `period_us`; expected one of: name, kind, enabled, input, qos, sched, cpus, duration_us",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"activity\"\nperiod_us = 100\n",
        "test.toml:8:13: plugin[0].period_us: must be between 10000 and 60000000 (got 100)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"activity\"\nhot_factor = 0.5\n",
        "test.toml:8:14: plugin[0].hot_factor: must be between 1 and 1000000 (got 0.5)",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"timesurface\"\nevery_events = 20000000\n",
        "test.toml:8:16: plugin[0].every_events: must be between 1 and 16777216 (got 20000000)",
    ),
    // Fisheye plugins.
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\ncalib = \"\"\n",
        "test.toml:8:9: plugin[0].calib: must name a calibration file or \"sim\" (the sim-panoramic lenses)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nfov_deg = 30.0\n",
        "test.toml:8:11: plugin[0].fov_deg: must be between 90 and 360 (got 30)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nthreads = 0\n",
        "test.toml:8:11: plugin[0].threads: must be between 1 and 16 (got 0)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nhalf = \"top\"\n",
        "test.toml:8:8: plugin[0].half: unknown variant `top`, expected one of `auto`, `full`, `left`, `right`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = []\n",
        "test.toml:8:9: plugin[0].views: give at least one view",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [\"pinhole:fx=100,width=64\"]\n",
        "test.toml:8:9: plugin[0].views: view 0: pinhole: missing key `height`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [\"equirect:width=64,height=32\"]\n",
        "test.toml:8:9: plugin[0].views: view 0: dewarp views are pinhole views (use kind = \"equirect\" for a panorama)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [{ fov = 200.0 }]\n",
        "test.toml:8:9: plugin[0].views: view 0: fov must be between 1 and 179 (got 200)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [{ hfov = 90.0 }]\n",
        "test.toml:8:10: plugin[0].views: view table: unknown field `hfov`, expected one of `yaw`, `pitch`, `roll`, `fov`, `width`, `height`",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [3]\n",
        "test.toml:8:10: plugin[0].views: invalid type: integer `3`, expected a view string (\"pinhole:...\") or a table { yaw, pitch, roll, fov, width, height }",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\nviews = [{ width = 640, height = 480 }, \"pinhole:fx=300,width=320,height=240\"]\n",
        "test.toml:8:9: plugin[0].views: view 1 is 320x240, view 0 640x480: the views of one output are planes of one frame and need one size",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dewarp\"\ncamera = 1\n",
        "test.toml:8:10: plugin[0].camera: invalid type: integer `1`, expected a string",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"equirect\"\nwidth = 1\n",
        "test.toml:8:9: plugin[0].width: must be between 2 and 16384 (got 1)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"equirect\"\nheight = 9000\n",
        "test.toml:8:10: plugin[0].height: must be between 1 and 8192 (got 9000)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"equirect\"\nwidth = 16384\nheight = 8192\n",
        "test.toml:8:9: plugin[0].width: a 16384x8192 panorama is 536870912 bytes, more than the 268435456 allowed",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"equirect\"\nyaw = nan\n",
        "test.toml:8:7: plugin[0].yaw: must be a finite number",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"equirect\"\nviews = []\n",
        "test.toml:8:1: plugin[0].views: unknown key `views`; expected one of: name, kind, enabled, input, qos, sched, cpus, calib, fov_deg, camera, half, width, height, yaw, pitch, roll, threads",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\ncameras = [\"front\"]\n",
        "test.toml:8:11: plugin[0].cameras: name two cameras (left half, right half) or none for the calibration's first two (got 1)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\nblend_deg = -1.0\n",
        "test.toml:8:13: plugin[0].blend_deg: must be between 0 and 180 (got -1)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\ngain_smoothing = 1.0\n",
        "test.toml:8:18: plugin[0].gain_smoothing: must be between 0 and 0.999 (got 1)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\ngain_max = 0.5\n",
        "test.toml:8:12: plugin[0].gain_max: must be between 1 and 4 (got 0.5)",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\ngain = 1\n",
        "test.toml:8:8: plugin[0].gain: invalid type: integer `1`, expected a boolean",
    ),
    (
        "[[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n[[plugin]]\nname = \"p\"\ninput = \"pano\"\nkind = \"dual-fisheye\"\ncamera = \"front\"\n",
        "test.toml:8:1: plugin[0].camera: unknown key `camera`; expected one of: name, kind, enabled, input, qos, sched, cpus, calib, fov_deg, cameras, width, height, yaw, pitch, roll, blend_deg, gain, gain_smoothing, gain_max, threads",
    ),
    // uvc.
    (
        "[[source]]\nname = \"t\"\nkind = \"uvc\"\ncodec = \"mjpeg\"\n",
        "test.toml:4:9: source[0].codec: the RICOH THETA streams H.264 only (use codec = \"h264\")",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"uvc\"\nwidth = 1001\n",
        "test.toml:4:9: source[0].width: must be even (got 1001)",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"uvc\"\nmodel = \"generic\"\n",
        "test.toml:1:1: source[0].vendor_id: a generic UVC camera needs vendor_id and product_id (or emulate = true)",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"uvc\"\nmodel = \"generic\"\nemulate = true\ntheta_live = true\n",
        "test.toml:6:14: source[0].theta_live: only for the RICOH THETA models (theta-v, theta-z1, theta-x), which have a still-image mode",
    ),
    // v4l2.
    (
        "[[source]]\nname = \"t\"\nkind = \"v4l2\"\nexposure_us = \"fast\"\n",
        "test.toml:4:15: source[0].exposure_us: invalid value: string \"fast\", expected an exposure time in microseconds or \"auto\"",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"v4l2\"\nexposure_us = 0\n",
        "test.toml:4:15: source[0].exposure_us: must be between 1 and 10000000 (got 0)",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"v4l2\"\nformat = \"rgb24\"\n",
        "test.toml:4:10: source[0].format: unknown variant `rgb24`, expected one of `yuyv`, `nv12`, `mjpeg`, `h264`",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"v4l2\"\nbuffers = 1\n",
        "test.toml:4:11: source[0].buffers: must be between 2 and 32 (got 1)",
    ),
    (
        "[[source]]\nname = \"t\"\nkind = \"v4l2\"\nemulate_bus = \"Bus 1\"\n",
        "test.toml:4:15: source[0].emulate_bus: invalid bus name \"Bus 1\": at most 32 characters of a-z, 0-9, - and _",
    ),
    // davis346.
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nemulate_rate_mev_s = 50.0\n",
        "test.toml:4:22: source[0].emulate_rate_mev_s: must be between 0.1 and 20 (got 50)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nexposure_us = 50000\n",
        "test.toml:4:15: source[0].exposure_us: must be shorter than frame_interval_us = 40000 (got 50000)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nserial = \"my cam\"\n",
        "test.toml:4:10: source[0].serial: invalid serial number \"my cam\": at most 64 printable ASCII characters without spaces",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nemulate = \"yes\"\n",
        "test.toml:4:11: source[0].emulate: invalid type: string \"yes\", expected a boolean",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nbias = 1\n",
        "test.toml:4:1: source[0].bias: unknown key `bias`; expected one of: name, kind, enabled, qos, sched, cpus, serial, emulate, emulate_rate_mev_s, emulate_unplug_every_ms, emulate_unplugged_ms, dvs, aps, imu, exposure_us, frame_interval_us, packet_us, max_packet_events, biases",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nbiases = { diffbn = [4, 39], onbm = [5, 255] }\n",
        "test.toml:4:10: source[0].biases: unknown bias `onbm` (known: apsoverflowlevel, apscas, adcrefhigh, adcreflow, adctestvoltage, localbufbn, padfollbn, diffbn, onbn, offbn, pixinvbn, prbp, prsfbp, refrbp, readoutbufbp, apsrosfbn, adccompbp, colsellowbn, dacbufbp, lcoltimeoutbn, aepdbn, aepuxbp, aepuybp, ifrefrbn, ifthrbn, biasbuffer, ssp, ssn)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nbiases = { diffbn = [8, 39] }\n",
        "test.toml:4:10: source[0].biases: `diffbn` takes [0..=7, 0..=255] (got [8, 39])",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"davis346\"\nemulate_unplug_every_ms = 40\nemulate_unplugged_ms = 20\n",
        "test.toml:5:24: source[0].emulate_unplugged_ms: must be less than half of emulate_unplug_every_ms = 40 (got 20)",
    ),
    // evk4.
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nspeed = -1.0\n",
        "test.toml:4:9: source[0].speed: must be between 0 and 1000 (got -1)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate_unplug_every_ms = 5\n",
        "test.toml:4:27: source[0].emulate_unplug_every_ms: must be between 10 and 3600000 (got 5)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate_unplug_every_ms = 100\nemulate_unplugged_ms = 60\n",
        "test.toml:5:24: source[0].emulate_unplugged_ms: must be less than half of emulate_unplug_every_ms = 100 (got 60)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_diff_on = 300\n",
        "test.toml:4:16: source[0].bias_diff_on: must be between -150 and 200 (got 300)",
    ),
    (
        // OpenEB's allowed ranges (imx636_bias_settings_iterator.h): refr -50..=255.
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_refr = -51\n",
        "test.toml:4:13: source[0].bias_refr: must be between -50 and 255 (got -51)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_hpf = -1\n",
        "test.toml:4:12: source[0].bias_hpf: must be between 0 and 255 (got -1)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate_board = \"evk5\"\n",
        "test.toml:4:17: source[0].emulate_board: unknown board `evk5`; one of: evk4, evk3-imx636, evk3-gen41, fx3, old-firmware, imx646",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_fo = 201\n",
        "test.toml:4:11: source[0].bias_fo: must be between -150 and 200 (got 201)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_dif = 3\n",
        "test.toml:4:1: source[0].bias_dif: unknown key `bias_dif`; expected one of: name, kind, enabled, qos, sched, cpus, serial, emulate, speed, loop, emulate_unplug_every_ms, emulate_unplugged_ms, emulate_board, bias_pr, bias_fo, bias_hpf, bias_diff_on, bias_diff, bias_diff_off, bias_inv, bias_refr, bias_reqpuy, bias_reqpux, bias_sendreqpdy, bias_unknown_1, bias_unknown_2, roi, erc_rate_mev_s, erc_period_us, trigger_in, transfers, transfer_kib, max_packet_events, wait_subscribers, bias_file, roi_mode, afk_low_hz, afk_high_hz, afk_duty_cycle, etf, etf_threshold_us, sync, emulate_sync_cable",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nroi = [1200, 0, 100, 10]\n",
        "test.toml:4:7: source[0].roi: must be [x, y, width, height] with width, height > 0 inside 1280x720 (got [1200, 0, 100, 10])",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nroi = [0, 0, 10]\n",
        "test.toml:4:7: source[0].roi: must be [x, y, width, height] with width, height > 0 inside 1280x720 (got [0, 0, 10])",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nerc_rate_mev_s = 5000.0\n",
        "test.toml:4:18: source[0].erc_rate_mev_s: must be between 0.001 and 1000 (got 5000)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nerc_period_us = 2000\n",
        "test.toml:4:17: source[0].erc_period_us: must be between 1 and 1023 (got 2000)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\ntrigger_in = 1\n",
        "test.toml:4:14: source[0].trigger_in: invalid type: integer `1`, expected a boolean",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate = true\n",
        "test.toml:4:11: source[0].emulate: invalid type: boolean `true`, expected a string",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\ntransfers = 1\n",
        "test.toml:4:13: source[0].transfers: must be between 2 and 4096 (got 1)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nserial = \"a b\"\n",
        "test.toml:4:10: source[0].serial: invalid serial number \"a b\": at most 64 printable ASCII characters without spaces",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nafk_low_hz = 40\n",
        "test.toml:4:14: source[0].afk_low_hz: must be between 50 and 520 (got 40)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nafk_low_hz = 200\nafk_high_hz = 100\n",
        "test.toml:5:15: source[0].afk_high_hz: must be at least afk_low_hz = 200 (got 100)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nafk_high_hz = 100\n",
        "test.toml:1:1: source[0].afk_low_hz: must be set (50..=520) for afk_high_hz / afk_duty_cycle to apply (0 = filter off)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nafk_low_hz = 100\nafk_duty_cycle = 0.0\n",
        "test.toml:5:18: source[0].afk_duty_cycle: must be over 0 and at most 100 (got 0)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\netf = \"stc\"\n",
        "test.toml:4:7: source[0].etf: unknown variant `stc`, expected one of `off`, `stc-cut-trail`, `stc-keep-trail`, `trail`",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\netf = \"trail\"\netf_threshold_us = 500\n",
        "test.toml:5:20: source[0].etf_threshold_us: must be between 1000 and 100000 (got 500)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\netf_threshold_us = 5000\n",
        "test.toml:1:1: source[0].etf: must name a mode (stc-cut-trail, stc-keep-trail, trail) for etf_threshold_us to apply",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nsync = \"master\"\n",
        "test.toml:4:8: source[0].sync: unknown variant `master`, expected one of `standalone`, `primary`, `secondary`",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nroi_mode = \"roni-window\"\n",
        "test.toml:4:12: source[0].roi_mode: unknown variant `roni-window`, expected `roi` or `roni`",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nemulate_sync_cable = \"a\"\n",
        "test.toml:4:22: source[0].emulate_sync_cable: only applies to an emulated camera (set `emulate`)",
    ),
    (
        "[[source]]\nname = \"cam\"\nkind = \"evk4\"\nbias_file = \"biases.txt\"\n",
        "test.toml:4:13: source[0].bias_file: must be a .bias file (got \"biases.txt\")",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"event-remap\"\n",
        "test.toml:4:1: plugin[0].calib: must name the event camera's calibration file",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"event-remap\"\ncalib = \"sim\"\n",
        "test.toml:8:9: plugin[0].calib: must name the event camera's calibration file",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"event-remap\"\ncalib = \"c.toml\"\nview = \"pinhole:fx=100,width=0,height=10\"\n",
        "test.toml:9:8: plugin[0].view: pinhole: width: bad value `0`: must be > 0",
    ),
    (
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n[[plugin]]\nname = \"r\"\ninput = \"dvs\"\nkind = \"event-remap\"\ncalib = \"c.toml\"\nfov_deg = 5.0\n",
        "test.toml:9:11: plugin[0].fov_deg: must be between 10 and 360 (got 5)",
    ),
    // Several inputs: only for multi-input kinds, each checked.
    (
        "[[source]]\nname = \"a\"\nkind = \"sim-surround\"\n[[plugin]]\nname = \"d\"\nkind = \"downscale\"\ninput = [\"a\", \"a\"]\n",
        "test.toml:7:9: plugin[0].input: kind `downscale` reads one input (a name, not an array)",
    ),
    (
        "[[source]]\nname = \"a\"\nkind = \"sim-surround\"\n[[plugin]]\nname = \"b\"\nkind = \"bev\"\ninput = [\"a\", \"x\"]\n",
        "test.toml:7:15: plugin[0].input: no source or plugin is named `x` (defined: a)",
    ),
    (
        "[[source]]\nname = \"a\"\nkind = \"sim-surround\"\ngain = 9.0\n",
        "test.toml:4:8: source[0].gain: must be between 0.25 and 4 (got 9)",
    ),
];

#[test]
fn invalid_configurations_give_exact_messages() {
    let mut failures = Vec::new();
    for (i, (text, expected)) in INVALID.iter().enumerate() {
        let got = match Config::from_str(text, "test.toml") {
            Ok(_) => "<accepted>".to_owned(),
            Err(e) => e.to_string(),
        };
        if got != *expected {
            failures.push(format!(
                "case {i}:\n{text}\n  expected: {expected}\n  got:      {got}"
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

fn parse(text: &str) -> Config {
    match Config::from_str(text, "test.toml") {
        Ok(config) => config,
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn builtin_default_is_the_documented_setup() {
    let config = Config::builtin();
    assert_eq!(config.origin, "<built-in>");
    assert_eq!(config.daemon, DaemonConfig::default());
    let names: Vec<&str> = config.sources.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["pano", "dvs"]);
    let names: Vec<&str> = config.plugins.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "pano-preview",
            "dvs-frame",
            "dvs-clean",
            "dvs-ts",
            "dvs-activity"
        ]
    );

    // The values the file spells out are the code's defaults, so the comments are the truth.
    let pano = config.source("pano").expect("pano");
    assert_eq!(
        pano.kind,
        SourceKind::SimPanoramic(SimPanoramicConfig::default())
    );
    assert_eq!(pano.streams(), [Stream::Frames]);
    let dvs = config.source("dvs").expect("dvs");
    assert_eq!(dvs.kind, SourceKind::SimEvents(SimEventsConfig::default()));
    assert_eq!(dvs.streams(), [Stream::Events]);
    for source in &config.sources {
        assert!(source.enabled);
        for &stream in source.streams() {
            assert_eq!(source.resolved_qos(stream), Qos::default_for(stream));
        }
    }

    let preview = config.plugin("pano-preview").expect("pano-preview");
    assert_eq!(preview.input, "pano");
    assert_eq!(
        preview.kind,
        PluginKind::Downscale(DownscaleConfig { factor: 4 })
    );
    assert_eq!(preview.kind.input_stream(), Stream::Frames);
    let frame = config.plugin("dvs-frame").expect("dvs-frame");
    assert_eq!(frame.input, "dvs");
    assert_eq!(
        frame.kind,
        PluginKind::EventFrame(EventFrameConfig::default())
    );
    assert_eq!(frame.kind.input_stream(), Stream::Events);
    assert_eq!(frame.streams(), [Stream::Frames]);
    assert_eq!(
        frame.resolved_qos(Stream::Frames),
        Qos::default_for(Stream::Frames)
    );
}

#[test]
fn every_example_parses() {
    let mut count = 0;
    for entry in std::fs::read_dir(examples_dir()).expect("examples/") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            if let Err(e) = Config::from_file(&path) {
                panic!("{e}");
            }
            count += 1;
        }
    }
    assert!(count >= 3, "only {count} examples");

    let test = Config::from_file(examples_dir().join("test-pattern.toml")).expect("parses");
    assert!(test.origin.ends_with("test-pattern.toml"));
    let SourceKind::SimPanoramic(pano) = &test.sources[0].kind else {
        panic!("pano is not sim-panoramic");
    };
    assert_eq!(
        (pano.width, pano.height, pano.fps, pano.pattern),
        (1024, 512, 30.0, Pattern::Test)
    );
    let SourceKind::SimEvents(dvs) = &test.sources[1].kind else {
        panic!("dvs is not sim-events");
    };
    assert_eq!(
        (dvs.width, dvs.height, dvs.pattern),
        (346, 260, Pattern::Test)
    );

    let evk = Config::from_file(examples_dir().join("event-camera-1280.toml")).expect("parses");
    let SourceKind::SimEvents(evk) = &evk.sources[0].kind else {
        panic!("not sim-events");
    };
    assert_eq!(
        (evk.width, evk.height, evk.rate_mev_s, evk.packet_us),
        (1280, 720, 20.0, 1000)
    );
}

#[test]
fn default_toml_documents_every_key() {
    let documented = |key: &str| {
        DEFAULT_TOML.lines().any(|line| {
            let line = line.trim_start_matches(['#', ' ']);
            line.starts_with(&format!("{key} =")) || line.starts_with(&format!("{key} "))
        })
    };
    let mut keys: Vec<&str> = vec!["name", "kind", "enabled", "input"];
    keys.extend(crate::table::fields_of::<DaemonConfig>());
    keys.extend(crate::table::fields_of::<QosConfig>());
    for registered in crate::source::SOURCE_KINDS {
        keys.extend((registered.fields)());
        assert!(
            DEFAULT_TOML.contains(registered.meta.kind),
            "{}",
            registered.meta.kind
        );
    }
    for registered in crate::plugin::PLUGIN_KINDS {
        keys.extend((registered.fields)());
        assert!(
            DEFAULT_TOML.contains(registered.meta.kind),
            "{}",
            registered.meta.kind
        );
    }
    assert!(keys.len() > 25, "{keys:?}");
    for key in keys {
        assert!(
            documented(key),
            "`{key}` is not documented in examples/default.toml"
        );
    }
}

#[test]
fn registries_are_consistent() {
    let mut kinds = Vec::new();
    for r in crate::source::SOURCE_KINDS {
        assert_eq!(
            r.meta.consumes, None,
            "source kind {} consumes",
            r.meta.kind
        );
        assert!(!r.meta.produces.is_empty());
        kinds.push(r.meta.kind);
    }
    for r in crate::plugin::PLUGIN_KINDS {
        assert!(
            r.meta.consumes.is_some(),
            "plugin kind {} consumes nothing",
            r.meta.kind
        );
        assert!(!r.meta.produces.is_empty());
        kinds.push(r.meta.kind);
    }
    let count = kinds.len();
    kinds.sort_unstable();
    kinds.dedup();
    assert_eq!(
        kinds.len(),
        count,
        "kind names must be unique across sources and plugins"
    );
    // The lists and their order are the kind tables' (`source_kinds!`, `plugin_kinds!`); the
    // messages of `INVALID` that list the known kinds pin them.
}

#[test]
fn no_iceoryx2_toml_under_config() {
    // iceoryx2 reads ./config/iceoryx2.toml relative to the working directory: a file of that
    // name here would silently reconfigure every process started from the workspace root.
    fn walk(dir: &Path, found: &mut Vec<std::path::PathBuf>) {
        for entry in std::fs::read_dir(dir).expect("readable") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                walk(&path, found);
            } else if path.file_name().is_some_and(|n| n == "iceoryx2.toml") {
                found.push(path);
            }
        }
    }
    let mut found = Vec::new();
    walk(Path::new(env!("CARGO_MANIFEST_DIR")), &mut found);
    assert!(found.is_empty(), "remove {found:?}");
}

#[test]
fn all_errors_are_collected_in_file_order() {
    let text = "\
[[plugin]]
name = \"small\"
kind = \"downscale\"
input = \"pano\"
factor = 99

[[source]]
name = \"pano\"
kind = \"sim-panoramic\"
enabled = \"yes\"

[daemon]
status_interval_ms = 1
";
    let errors = Config::from_str_all(text, "many.toml").expect_err("invalid");
    let lines: Vec<String> = errors.iter().map(ToString::to_string).collect();
    assert_eq!(
        lines,
        [
            "many.toml:5:10: plugin[0].factor: must be between 2 and 16 (got 99)",
            "many.toml:10:11: source[0].enabled: invalid type: string \"yes\", expected a boolean",
            "many.toml:13:22: daemon.status_interval_ms: must be between 50 and 60000 (got 1)",
        ]
    );
    assert_eq!(errors[0].kind, ErrorKind::Invalid);
    assert_eq!(errors[1].kind, ErrorKind::Schema);
    let first = Config::from_str(text, "many.toml").expect_err("invalid");
    assert_eq!(first, errors[0]);
    assert_eq!(
        (
            first.file.as_str(),
            first.line,
            first.column,
            first.key_path.as_str()
        ),
        ("many.toml", 5, 10, "plugin[0].factor")
    );
    assert_eq!(first.reason, "must be between 2 and 16 (got 99)");
}

#[test]
fn syntax_errors_are_classified() {
    let e = Config::from_str("a = [1, 2\n", "x.toml").expect_err("invalid");
    assert_eq!(e.kind, ErrorKind::Syntax);
}

#[test]
fn unreadable_file_names_the_file() {
    let e = Config::from_file("/nonexistent/panoptes.toml").expect_err("missing");
    assert_eq!(e.kind, ErrorKind::Read);
    assert_eq!(e.file, "/nonexistent/panoptes.toml");
    assert!(
        e.to_string()
            .starts_with("/nonexistent/panoptes.toml:1:1: <file>: cannot read the file: "),
        "{e}"
    );
}

#[test]
fn minimal_and_empty_configs() {
    let empty = parse("");
    assert!(empty.sources.is_empty() && empty.plugins.is_empty());
    assert_eq!(empty.daemon, DaemonConfig::default());

    let config = parse("[[source]]\nname = \"s\"\nkind = \"sim-events\"\nenabled = false\n");
    assert!(!config.sources[0].enabled);
    assert_eq!(
        config.sources[0].kind,
        SourceKind::SimEvents(SimEventsConfig::default())
    );
    assert_eq!(config.sources[0].kind.kind_name(), "sim-events");
}

#[test]
fn qos_overrides_resolve_per_key() {
    let config = parse(
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n\
         [source.qos.events]\nbuffer = 1024\noverflow = \"drop-oldest\"\n",
    );
    let dvs = &config.sources[0];
    assert_eq!(dvs.qos.frames, None);
    assert_eq!(
        dvs.resolved_qos(Stream::Events),
        Qos {
            max_subscribers: 8,
            buffer: 1024,
            history: 0,
            max_loaned: 4,
            overflow: Overflow::DropOldest,
        }
    );
}

#[test]
fn plugins_start_after_their_inputs() {
    let config = parse(
        "[[plugin]]\nname = \"c\"\nkind = \"downscale\"\ninput = \"b\"\n\
         [[plugin]]\nname = \"b\"\nkind = \"downscale\"\ninput = \"a\"\n\
         [[plugin]]\nname = \"d\"\nkind = \"event-frame\"\ninput = \"dvs\"\n\
         [[plugin]]\nname = \"a\"\nkind = \"downscale\"\ninput = \"pano\"\n\
         [[source]]\nname = \"pano\"\nkind = \"sim-panoramic\"\n\
         [[source]]\nname = \"dvs\"\nkind = \"sim-events\"\n",
    );
    let order: Vec<&str> = config
        .plugins_in_order()
        .iter()
        .map(|p| p.name.as_str())
        .collect();
    assert_eq!(order, ["a", "b", "c", "d"]);
}

#[test]
fn columns_count_characters() {
    // `é` is two bytes but one column: `fps`'s value is at character column 55.
    let text = "source = [{ name = \"é\", kind = \"sim-panoramic\", fps = 0 }]\n";
    let errors = Config::from_str_all(text, "u.toml").expect_err("invalid");
    let lines: Vec<String> = errors.iter().map(ToString::to_string).collect();
    assert_eq!(
        lines,
        [
            "u.toml:1:20: source[0].name: invalid name \"é\": must match [a-z0-9][a-z0-9_-]{0,62} \
             (lowercase letters, digits, `_`, `-`; at most 63 characters)",
            "u.toml:1:55: source[0].fps: must be between 0.1 and 240 (got 0)",
        ]
    );
}

#[test]
fn v4l2_examples_parse_with_their_keys() {
    use crate::{V4l2Exposure, V4l2Format};
    let dual = Config::from_file(examples_dir().join("dual-fisheye-v4l2.toml")).expect("parses");
    let SourceKind::V4l2(cam) = &dual.sources[0].kind else {
        panic!("not v4l2");
    };
    assert_eq!(
        (cam.device.as_str(), cam.format, cam.width, cam.height),
        ("Insta360", V4l2Format::Mjpeg, 2880, 1440)
    );
    assert_eq!(cam.exposure_us, Some(V4l2Exposure::Auto));
    assert!(cam.publishes_raw());
    let one = Config::from_file(examples_dir().join("usb-fisheye-v4l2.toml")).expect("parses");
    let SourceKind::V4l2(cam) = &one.sources[0].kind else {
        panic!("not v4l2");
    };
    assert_eq!(cam.exposure_us, Some(V4l2Exposure::Us(10_000)));
    assert_eq!(cam.gain, Some(32));
    assert_eq!(one.sources[0].streams(), [Stream::Frames, Stream::Raw]);
}

#[test]
fn sched_and_cpus_parse_on_sources_and_plugins() {
    use panoptes_proto::sched::SchedPolicy;
    let text = "[daemon]\nlock_memory = true\n[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nsched = \"fifo:50\"\ncpus = [1]\n[[plugin]]\nname = \"f\"\ninput = \"dvs\"\nkind = \"event-frame\"\nsched = \"batch\"\ncpus = [0, 1]\n[[plugin]]\nname = \"g\"\ninput = \"dvs\"\nkind = \"event-frame\"\n";
    let config = Config::from_str(text, "t.toml").expect("valid");
    assert!(config.daemon.lock_memory);
    assert_eq!(config.sources[0].sched, Some(SchedPolicy::Fifo(50)));
    assert_eq!(config.sources[0].cpus, Some(vec![1]));
    assert_eq!(config.plugins[0].sched, Some(SchedPolicy::Batch));
    assert_eq!(config.plugins[0].cpus, Some(vec![0, 1]));
    assert_eq!(
        (config.plugins[1].sched, config.plugins[1].cpus.as_ref()),
        (None, None)
    );
    assert!(!Config::builtin().daemon.lock_memory);
    // Both problems of one table are reported.
    let bad = "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nsched = \"idle:3\"\ncpus = []\n";
    let errors = Config::from_str_all(bad, "b.toml").expect_err("invalid");
    let messages: Vec<String> = errors.iter().map(ToString::to_string).collect();
    assert_eq!(
        messages,
        [
            "b.toml:4:9: source[0].sched: `idle` takes no number",
            "b.toml:5:8: source[0].cpus: must list at least one CPU",
        ]
    );
}
