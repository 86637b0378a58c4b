//! The `event-remap` plugin in the daemon: events of a simulated fisheye event camera arrive
//! in another process in the virtual view's pixel grid, and the sensor's bearing vectors are
//! published once and still reach a late subscriber.

use std::time::Duration;

use panoptes_tests::{Daemon, Scratch, bin, finish, json_lines};

fn probe(d: &Daemon, args: &[&str]) -> Vec<serde_json::Value> {
    let child = d.spawn_in_domain(&bin("panoptes-probe"), args);
    let (ok, stdout, stderr) = finish(child, Duration::from_secs(40));
    assert!(ok, "probe {args:?} failed: {stderr}");
    json_lines(&stdout)
}

#[test]
fn events_land_in_the_view_and_bearings_reach_late_subscribers() {
    let dir = Scratch::new("evremap");
    let calib = dir.write(
        "fisheye.toml",
        "[camera]\nmodel = \"kb4\"\nwidth = 346\nheight = 260\nfx = 110\nfy = 110\ncx = 172.5\ncy = 129.5\nk1 = 0.02\nk2 = -0.01\n",
    );
    let toml = format!(
        "[[source]]\nname = \"dvs\"\nkind = \"sim-events\"\nrate_mev_s = 1.0\n\
         [[plugin]]\nname = \"view\"\nkind = \"event-remap\"\ninput = \"dvs\"\ncalib = {:?}\n\
         view = \"pinhole:fx=100,width=200,height=150,yaw=10\"\n",
        calib.to_string_lossy()
    );
    let d = Daemon::start(&toml);
    let s = &probe(&d, &["panoptes/view/events", "--count", "50"])[0];
    assert_eq!(
        (s["width"].as_u64(), s["height"].as_u64()),
        (Some(200), Some(150)),
        "{s}"
    );
    assert!(s["count"].as_u64() > Some(1000), "{s}");
    assert!(
        s["max_x"].as_u64() < Some(200) && s["max_y"].as_u64() < Some(150),
        "{s}"
    );
    assert_eq!(s["lost"].as_u64(), Some(0), "{s}");
    // The bearings were published once, long before this subscriber: history delivers them.
    std::thread::sleep(Duration::from_millis(300));
    let lines = probe(
        &d,
        &["panoptes/view/frames", "--count", "1", "--frames-json"],
    );
    let f = lines
        .iter()
        .find(|l| l.get("planes").is_some())
        .expect("a frame line");
    assert_eq!(
        (
            f["planes"].as_u64(),
            f["width"].as_u64(),
            f["height"].as_u64()
        ),
        (Some(3), Some(346), Some(260)),
        "{f}"
    );
    assert!(
        f["max"].as_f64() <= Some(1.0 + 1e-6) && f["min"].as_f64() >= Some(-1.0 - 1e-6),
        "{f}"
    );
}
