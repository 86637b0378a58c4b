//! `sched`, `cpus` and `lock_memory` end to end: the real daemon in its own domain, the policies
//! read back from the kernel (`/proc/<pid>/task/*/stat` and `status`), `panoptes status`,
//! `panoptes set` changing them live, and a daemon that may not use real-time policies
//! (started without `CAP_SYS_NICE` and with `RLIMIT_RTPRIO` 0) warning and running.

use std::process::Command;
use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, json_lines};

/// What the kernel says of one thread.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Thread {
    tid: u32,
    name: String,
    /// `SCHED_*`: 0 other, 1 fifo, 2 rr, 3 batch, 5 idle.
    policy: u32,
    rt_priority: u32,
    nice: i32,
    /// `Cpus_allowed_list`, e.g. `0-1`.
    cpus: String,
}

/// Every thread of process `pid`.
fn threads(pid: u32) -> Vec<Thread> {
    let mut out = Vec::new();
    let Ok(dir) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for entry in dir.flatten() {
        let path = entry.path();
        let Ok(stat) = std::fs::read_to_string(path.join("stat")) else {
            continue;
        };
        let Some((head, tail)) = stat.rsplit_once(')') else {
            continue;
        };
        let name = head.split_once('(').map_or("", |(_, n)| n).to_owned();
        // Fields from the third (state) on: nice is field 19, rt_priority 40, policy 41.
        let fields: Vec<&str> = tail.split_whitespace().collect();
        let field = |n: usize| fields.get(n - 3).copied().unwrap_or("0");
        let status = std::fs::read_to_string(path.join("status")).unwrap_or_default();
        let cpus = status
            .lines()
            .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
            .unwrap_or("")
            .trim()
            .to_owned();
        out.push(Thread {
            tid: entry.file_name().to_string_lossy().parse().unwrap_or(0),
            name,
            policy: field(41).parse().unwrap_or(99),
            rt_priority: field(40).parse().unwrap_or(0),
            nice: field(19).parse().unwrap_or(99),
            cpus,
        });
    }
    out
}

/// The thread of `pid` called `name`, once `ok` holds for it (panics after 20 s with what
/// was seen).
fn thread_where(d: &Daemon, name: &str, ok: impl Fn(&Thread) -> bool) -> Thread {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let all = threads(d.pid());
        if let Some(t) = all.iter().find(|t| t.name == name && ok(t)) {
            return t.clone();
        }
        assert!(
            Instant::now() < deadline,
            "thread {name}: not as expected; threads: {all:#?}\nlog:\n{}",
            d.log()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `panoptes status --json`'s line of node `name`, once `ok` holds for it.
fn status_where(
    d: &Daemon,
    name: &str,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let out = d.cli(&["status", "--json", "--timeout-s", "2"]);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let node = json_lines(&text).into_iter().find(|n| n["name"] == name);
        if let Some(n) = &node
            && ok(n)
        {
            return n.clone();
        }
        assert!(
            Instant::now() < deadline,
            "status of {name} not as expected: {node:?}\nlog:\n{}",
            d.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// `panoptes set ...`: (exit code, stdout, stderr).
fn set(d: &Daemon, args: &[&str]) -> (i32, String, String) {
    let mut all = vec!["set"];
    all.extend_from_slice(args);
    all.extend_from_slice(&["--timeout-s", "10"]);
    let out = d.cli(&all);
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).trim().to_owned(),
        String::from_utf8_lossy(&out.stderr).trim().to_owned(),
    )
}

/// The last CPU this test process may use (`1` on the 2-core machine, `0` on one core).
fn last_cpu() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()) - 1
}

const TOML: &str = "\
[daemon]
status_interval_ms = 100
lock_memory = true

[[source]]
name = \"dvs\"
kind = \"sim-events\"
rate_mev_s = 0.1
sched = \"fifo:20\"
cpus = [0]

[[source]]
name = \"pano\"
kind = \"sim-panoramic\"
width = 512
height = 256
fps = 5.0
sched = \"nice:3\"

[[plugin]]
name = \"frame\"
kind = \"event-frame\"
input = \"dvs\"
sched = \"nice:5\"

[[plugin]]
name = \"stitch\"
kind = \"dual-fisheye\"
input = \"pano\"
calib = \"sim\"
width = 256
height = 128
threads = 2
sched = \"batch\"
";

#[test]
fn policies_and_cpus_are_applied_shown_and_changed_live() {
    let d = Daemon::start(TOML);

    // Each node's own thread, as configured.
    let dvs = thread_where(&d, "src-dvs", |t| t.policy == 1);
    assert_eq!((dvs.rt_priority, dvs.cpus.as_str()), (20, "0"), "{dvs:?}");
    let pano = thread_where(&d, "src-pano", |t| t.policy == 0);
    assert_eq!(pano.nice, 3, "{pano:?}");
    let frame = thread_where(&d, "plg-frame", |t| t.policy == 0);
    assert_eq!(frame.nice, 5, "{frame:?}");
    thread_where(&d, "plg-stitch", |t| t.policy == 3);
    // The band worker of the stitch's remapper, started while the plugin was built on the
    // daemon's main thread, got the plugin's policy too.
    thread_where(&d, "remap-1", |t| t.policy == 3);
    // Everything else keeps the daemon's own.
    let main = threads(d.pid())
        .into_iter()
        .find(|t| t.tid == d.pid())
        .expect("main thread");
    assert_eq!((main.policy, main.nice), (0, 0), "{main:?}");

    // `panoptes status` reads them back from the kernel.
    let s = status_where(&d, "dvs", |n| n["sched"] == "fifo:20");
    assert_eq!(s["sched_priority"], 20);
    assert_eq!(s["cpus"], serde_json::json!([0]));
    assert!(s["sched_warning"].is_null(), "{s}");
    assert!(
        s["threads"]
            .as_array()
            .is_some_and(|t| t.iter().any(|t| t["name"] == "src-dvs")),
        "{s}"
    );
    let s = status_where(&d, "stitch", |n| n["sched"] == "batch");
    assert!(
        s["threads"].as_array().is_some_and(|t| t
            .iter()
            .any(|t| t["name"] == "remap-1" && t["sched"] == "batch")),
        "{s}"
    );
    status_where(&d, "frame", |n| n["sched"] == "nice:5" && n["nice"] == 5);
    let text = d.cli(&["status"]);
    let text = String::from_utf8_lossy(&text.stdout).to_string();
    assert!(
        text.contains("sched fifo:20 cpus 0; threads: src-dvs fifo:20 cpus 0"),
        "{text}"
    );

    // lock_memory: the daemon's pages are locked.
    let status = std::fs::read_to_string(format!("/proc/{}/status", d.pid())).expect("status");
    let locked_kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmLck:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmLck");
    assert!(locked_kb > 0, "{status}");

    // Live changes, for a source and for a plugin, through the node's own thread.
    let (code, out, err) = set(&d, &["dvs", "sched", "fifo:30"]);
    assert_eq!(code, 0, "{out} {err}\n{}", d.log());
    assert_eq!(out, "dvs: sched = fifo:30: applied to 1 thread(s)");
    let dvs = thread_where(&d, "src-dvs", |t| t.rt_priority == 30);
    assert_eq!((dvs.policy, dvs.cpus.as_str()), (1, "0"));
    let cpu = last_cpu().to_string();
    let (code, out, err) = set(&d, &["frame", "cpus", &cpu]);
    assert_eq!(code, 0, "{out} {err}");
    assert_eq!(out, format!("frame: cpus = {cpu}: applied to 1 thread(s)"));
    let frame = thread_where(&d, "plg-frame", |t| t.cpus == cpu);
    assert_eq!((frame.policy, frame.nice), (0, 5));
    let (code, _, err) = set(&d, &["stitch", "sched", "nice:2"]);
    assert_eq!(code, 0, "{err}");
    thread_where(&d, "remap-1", |t| t.policy == 0 && t.nice == 2);
    thread_where(&d, "plg-stitch", |t| t.policy == 0 && t.nice == 2);
    status_where(&d, "dvs", |n| n["sched"] == "fifo:30");

    // Bad values are refused with the reason; the key list names the common keys.
    let (code, _, err) = set(&d, &["dvs", "sched", "fifo:100"]);
    assert_eq!(code, 1);
    assert_eq!(
        err,
        "panoptes set: dvs: sched: the priority of `fifo` must be between 1 and 99 (got 100)"
    );
    let (code, _, err) = set(&d, &["frame", "cpus", "0,0"]);
    assert_eq!(code, 1);
    assert_eq!(err, "panoptes set: frame: cpus: CPU 0 is listed twice");
    let (code, _, err) = set(&d, &["frame", "bogus", "1"]);
    assert_eq!(code, 1);
    assert!(err.ends_with("sched, cpus)"), "{err}");
    thread_where(&d, "src-dvs", |t| t.rt_priority == 30);
}

#[test]
fn a_policy_the_daemon_may_not_use_is_a_warning_and_the_node_runs() {
    // Root has CAP_SYS_NICE, which overrides RLIMIT_RTPRIO: take it out of the bounding and
    // inheritable sets (util-linux's setpriv), and lower RLIMIT_RTPRIO to 0 (prlimit).
    let probe = Command::new("setpriv")
        .args([
            "--inh-caps=-sys_nice",
            "--bounding-set=-sys_nice",
            "--",
            "true",
        ])
        .status();
    if !probe.is_ok_and(|s| s.success()) {
        eprintln!("skipped: setpriv cannot drop CAP_SYS_NICE here");
        return;
    }
    let toml = "[daemon]\nstatus_interval_ms = 100\nlock_memory = true\n\n\
                [[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nrate_mev_s = 0.1\n\
                sched = \"rr:40\"\n\n\
                [[plugin]]\nname = \"frame\"\nkind = \"event-frame\"\ninput = \"dvs\"\n\
                sched = \"fifo:10\"\n";
    let d = Daemon::start_wrapped(
        toml,
        &[
            "setpriv",
            "--inh-caps=-sys_nice",
            "--bounding-set=-sys_nice",
            "--",
            "prlimit",
            "--rtprio=0:0",
            "--",
        ],
    );
    // Running, with the normal policy.
    let s = status_where(&d, "dvs", |n| {
        n["state"] == "running" && n["sched"] == "other"
    });
    let warning = s["sched_warning"].as_str().unwrap_or("").to_owned();
    assert!(
        warning.starts_with("sched = \"rr:40\" not applied to thread src-dvs: SCHED_RR priority 40: not permitted (needs CAP_SYS_NICE or RLIMIT_RTPRIO >= 40 (RLIMIT_RTPRIO is 0)"),
        "{warning}"
    );
    status_where(&d, "frame", |n| {
        n["state"] == "running"
            && n["sched"] == "other"
            && n["sched_warning"]
                .as_str()
                .is_some_and(|w| w.contains("SCHED_FIFO priority 10: not permitted"))
    });
    thread_where(&d, "src-dvs", |t| t.policy == 0);
    // Each warning in the log once, naming the node and the policy.
    let log = d.log();
    let lines: Vec<&str> = log
        .lines()
        .filter(|l| l.contains("not permitted"))
        .collect();
    assert_eq!(lines.len(), 2, "{log}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains("node=dvs") && l.contains("rr:40")),
        "{log}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.contains("node=frame") && l.contains("fifo:10")),
        "{log}"
    );
    // The data flows.
    let out = d.cli(&["echo", "dvs/events", "--count", "3", "--timeout-s", "10"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // A live real-time change is refused with the reason; a permitted one works.
    let (code, _, err) = set(&d, &["dvs", "sched", "fifo:50"]);
    assert_eq!(code, 1);
    assert!(
        err.contains("SCHED_FIFO priority 50: not permitted"),
        "{err}"
    );
    let (code, out, err) = set(&d, &["dvs", "sched", "nice:4"]);
    assert_eq!(
        (code, out.as_str()),
        (0, "dvs: sched = nice:4: applied to 1 thread(s)"),
        "{err}"
    );
    thread_where(&d, "src-dvs", |t| t.policy == 0 && t.nice == 4);

    // A subscriber asking for real time without the permission is told why.
    let out = Command::new("setpriv")
        .args([
            "--inh-caps=-sys_nice",
            "--bounding-set=-sys_nice",
            "--",
            "prlimit",
            "--rtprio=0:0",
            "--",
        ])
        .arg(panoptes_tests::bin("panoptes"))
        .args([
            "latency",
            "dvs/events",
            "--count",
            "3",
            "--sched",
            "fifo:50",
            "--timeout-s",
            "5",
        ])
        .env("PANOPTES_DOMAIN", &d.domain)
        .output()
        .expect("run panoptes");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("SCHED_FIFO priority 50: not permitted"),
        "{err}"
    );
}

#[test]
fn latency_reports_p999_and_applies_sched_to_the_subscriber() {
    let d = Daemon::start("[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nrate_mev_s = 0.1\n");
    let out = d.cli(&[
        "latency",
        "dvs/events",
        "--count",
        "50",
        "--sched",
        "fifo:10",
        "--cpus",
        "0",
        "--json",
        "--timeout-s",
        "10",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json_lines(&String::from_utf8_lossy(&out.stdout))
        .pop()
        .expect("one line");
    assert_eq!(v["n"], 50, "{v}");
    for key in ["p50_us", "p99_us", "p999_us", "max_us"] {
        assert!(v[key].as_f64().is_some_and(|x| x >= 0.0), "{key}: {v}");
    }
    assert!(v["p50_us"].as_f64() <= v["p999_us"].as_f64());
    assert!(v["p999_us"].as_f64() <= v["max_us"].as_f64());
    // A simulator stamps no USB arrival: no arrival keys.
    assert!(v.get("arrival_p99_us").is_none(), "{v}");
    let out = d.cli(&["echo", "dvs/events", "--count", "1", "--sched", "fifo:0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr)
            .contains("the priority of `fifo` must be between 1 and 99 (got 0)")
    );
}

#[test]
fn a_camera_sources_usb_thread_takes_its_policy_and_follows_live_changes() {
    let Some(recording) = panoptes_tests::fixture("events/moving_edges_evt3.raw") else {
        return;
    };
    let d = Daemon::start(&format!(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"cam\"\nkind = \"evk4\"\n\
         emulate = {:?}\nloop = true\nsched = \"nice:4\"\n",
        recording.display().to_string()
    ));
    // The emulator's USB thread, started by the source's thread once it streams, inherits
    // the source's policy ...
    thread_where(&d, "usb-emu-81", |t| t.policy == 0 && t.nice == 4);
    // ... is listed with the node in `panoptes status` ...
    status_where(&d, "cam", |n| {
        n["threads"].as_array().is_some_and(|t| {
            t.iter()
                .any(|t| t["name"] == "usb-emu-81" && t["sched"] == "nice:4")
        })
    });
    // ... and follows `panoptes set`, though it started before the change.
    let (code, out, err) = set(&d, &["cam", "sched", "nice:7"]);
    assert_eq!(code, 0, "{out} {err}");
    assert_eq!(out, "cam: sched = nice:7: applied to 2 thread(s)");
    thread_where(&d, "usb-emu-81", |t| t.policy == 0 && t.nice == 7);
    thread_where(&d, "src-cam", |t| t.policy == 0 && t.nice == 7);
    let cpu = last_cpu().to_string();
    let (code, out, err) = set(&d, &["cam", "cpus", &cpu]);
    assert_eq!(code, 0, "{out} {err}");
    thread_where(&d, "usb-emu-81", |t| t.cpus == cpu);

    // The camera's headers carry the USB arrival time: `panoptes latency` reports it.
    let out = d.cli(&[
        "latency",
        "cam/events",
        "--count",
        "200",
        "--json",
        "--timeout-s",
        "10",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json_lines(&String::from_utf8_lossy(&out.stdout))
        .pop()
        .expect("one line");
    assert_eq!(v["arrival_n"], 200, "{v}");
    for key in [
        "arrival_p50_us",
        "arrival_p99_us",
        "arrival_p999_us",
        "arrival_max_us",
    ] {
        assert!(v[key].as_f64().is_some_and(|x| x > 0.0), "{key}: {v}");
    }
    // Arrival to receive includes publish to receive.
    assert!(v["arrival_p50_us"].as_f64() >= v["p50_us"].as_f64(), "{v}");
}
