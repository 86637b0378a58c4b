//! The emulated DAVIS346 through the daemon, its cable unplugged on a schedule
//! (`emulate_unplug_every_ms`): the source reopens the camera by itself each time, 50 times,
//! without a supervisor restart, and keeps publishing. (The EVK4's counterpart is in
//! `tests/tests/evk4.rs`.)

use std::time::{Duration, Instant};

use panoptes_tests::{Daemon, bin, finish, json_lines};

#[test]
fn unplugged_fifty_times_the_emulated_davis346_recovers_without_a_restart() {
    let d = Daemon::start(
        "[daemon]\nstatus_interval_ms = 100\n\n[[source]]\nname = \"davis\"\nkind = \"davis346\"\n\
         emulate = true\nemulate_rate_mev_s = 1.0\nemulate_unplug_every_ms = 50\n\
         emulate_unplugged_ms = 10\n\n[source.qos.events]\nbuffer = 1024\n",
    );
    let deadline = Instant::now() + Duration::from_secs(30);
    let reconnects = |log: &str| log.matches("davis346 reconnected").count();
    while reconnects(&d.log()) < 50 && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = d.log();
    assert!(
        reconnects(&log) >= 50,
        "{} recoveries in 30 s:\n{log}",
        reconnects(&log)
    );
    let child = d.spawn_in_domain(
        &bin("panoptes-probe"),
        &[
            "panoptes/davis/events",
            "--until-events",
            "20000",
            "--timeout-s",
            "20",
        ],
    );
    let (ok, out, err) = finish(child, Duration::from_secs(40));
    assert!(ok, "probe failed: {out} {err}\n{}", d.log());
    let status = d.cli(&["status", "--json", "--timeout-s", "5"]);
    let text = String::from_utf8_lossy(&status.stdout).to_string();
    let node = json_lines(&text)
        .into_iter()
        .find(|n| n["name"] == "davis")
        .unwrap_or_else(|| panic!("no node davis in {text}"));
    assert_eq!(node["restarts"], 0, "{node}");
    assert_eq!(node["state"], "running", "{node}");
}
