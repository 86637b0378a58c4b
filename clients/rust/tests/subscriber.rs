//! End-to-end tests of the client library against in-process and child-process publishers,
//! each in its own domain.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on any error")]

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use panoptes_client::testing::{StatusPublisher, TestPublisher, unique_domain};
use panoptes_client::{
    ClientError, Events, Frames, NodeStatus, StatusReport, SubscribeOptions, fetch_status, ipc,
    list_services, subscribe_events, subscribe_frames,
};
use panoptes_proto::pattern;

const T: Duration = Duration::from_secs(5);

fn opts() -> SubscribeOptions {
    SubscribeOptions::default()
}

#[test]
fn frames_round_trip_with_pattern() {
    let d = unique_domain("rt");
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 4096).unwrap();
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut sub = subscribe_frames(&node, "cam/frames", &opts()).unwrap();
    for seq in 0..10 {
        p.send_pattern_frame(seq, 1000 + seq as usize).unwrap();
        let f = sub.recv_timeout(T).unwrap().expect("frame");
        assert_eq!(f.header().seq, seq);
        assert_eq!(f.data().len(), 1000 + seq as usize);
        assert_eq!(pattern::check_frame(seq, f.data()), None);
        assert!(f.header().host_ns <= panoptes_client::monotonic_ns());
    }
    assert_eq!(sub.lost(), 0);
    assert_eq!(sub.restarts(), 0);
    assert_eq!(sub.stats().received, 10);
}

#[test]
fn events_round_trip_with_pattern() {
    let d = unique_domain("ev");
    let p = TestPublisher::<Events>::create(Some(&d), "panoptes/dvs/events", 0, 1024).unwrap();
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut sub = subscribe_events(&node, "panoptes/dvs/events", &opts()).unwrap();
    for seq in 0..5 {
        let n = pattern::packet_event_count(seq, 500);
        p.send_pattern_events(seq, n, 1000, 346, 260).unwrap();
        let e = sub.recv_timeout(T).unwrap().expect("packet");
        assert_eq!(e.header().count, n);
        assert_eq!(e.events().len() as u64, n);
        assert_eq!(pattern::check_events(seq, e.events(), 1000, 346, 260), None);
    }
}

#[test]
fn gaps_are_counted() {
    let d = unique_domain("gap");
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 64).unwrap();
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut sub = subscribe_frames(&node, "cam/frames", &opts()).unwrap();
    for seq in [0, 1, 5, 6] {
        p.send_pattern_frame(seq, 8).unwrap();
    }
    let mut lost_before = vec![];
    while let Some(f) = sub.recv_timeout(Duration::from_millis(200)).unwrap() {
        lost_before.push(f.lost_before());
    }
    assert_eq!(lost_before, vec![0, 0, 3, 0]);
    assert_eq!(sub.lost(), 3);
}

#[test]
fn timeout_without_data() {
    let d = unique_domain("to");
    let _p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 64).unwrap();
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut sub = subscribe_frames(&node, "cam/frames", &opts()).unwrap();
    let start = Instant::now();
    assert!(
        sub.recv_timeout(Duration::from_millis(150))
            .unwrap()
            .is_none()
    );
    let el = start.elapsed();
    assert!(
        el >= Duration::from_millis(150) && el < Duration::from_secs(2),
        "{el:?}"
    );
    assert!(sub.try_recv().unwrap().is_none());
}

#[test]
fn missing_service_is_reported_with_domain() {
    let d = unique_domain("nf");
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let o = SubscribeOptions {
        wait_for_service: Some(Duration::from_millis(200)),
        ..opts()
    };
    let err = subscribe_frames(&node, "x/frames", &o).unwrap_err();
    assert!(matches!(err, ClientError::ServiceNotFound { .. }));
    assert_eq!(
        err.to_string(),
        format!("service panoptes/x/frames not found in domain '{d}' (is panoptesd running?)")
    );
    let err = subscribe_frames(&node, "x/events", &o).unwrap_err();
    assert!(matches!(err, ClientError::WrongStream { .. }), "{err}");
}

#[test]
fn lazy_subscriber_connects_when_the_service_appears() {
    let d = unique_domain("lazy");
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let o = SubscribeOptions {
        wait_for_service: None,
        retry_interval: Duration::from_millis(20),
        ..opts()
    };
    let mut sub = subscribe_frames(&node, "cam/frames", &o).unwrap();
    assert!(!sub.is_connected());
    let d2 = d.clone();
    let publisher = std::thread::Builder::new()
        .name("late-publisher".into())
        .spawn(move || {
            std::thread::sleep(Duration::from_millis(300));
            let p =
                TestPublisher::<Frames>::create(Some(&d2), "panoptes/cam/frames", 0, 64).unwrap();
            for seq in 0..200 {
                p.send_pattern_frame(seq, 16).unwrap();
                std::thread::sleep(Duration::from_millis(10));
            }
        })
        .unwrap();
    let f = sub
        .recv_timeout(T)
        .unwrap()
        .expect("frame after the service appeared");
    assert_eq!(pattern::check_frame(f.header().seq, f.data()), None);
    drop(f);
    drop(sub);
    publisher.join().unwrap();
}

#[test]
fn domains_are_isolated() {
    let a = unique_domain("iso");
    let b = format!("{a}_b");
    let _p = TestPublisher::<Frames>::create(Some(&a), "panoptes/cam/frames", 0, 64).unwrap();
    let na = ipc::node_for("t", Some(&a)).unwrap();
    let nb = ipc::node_for("t", Some(&b)).unwrap();
    let la = list_services(&na).unwrap();
    assert_eq!(la.len(), 1);
    assert_eq!(la[0].node, "cam");
    assert_eq!(la[0].stream, panoptes_proto::Stream::Frames);
    assert!(list_services(&nb).unwrap().is_empty());
    // The default domain (read only) does not see domain services either.
    let nd = ipc::node_for("t", None).unwrap();
    let ours = format!("iox2.{a}.");
    assert!(
        list_services(&nd)
            .unwrap()
            .iter()
            .all(|s| !s.service.contains(&ours))
    );
    let o = SubscribeOptions {
        wait_for_service: Some(Duration::from_millis(100)),
        ..opts()
    };
    assert!(subscribe_frames(&nb, "cam/frames", &o).is_err());
}

/// A publisher dropped cleanly and replaced by one in a fresh node: the subscriber keeps
/// receiving and reports one restart, not a gap.
#[test]
fn reconnects_after_in_process_publisher_restart() {
    let d = unique_domain("rs");
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 64).unwrap();
    let mut sub = subscribe_frames(&node, "cam/frames", &opts()).unwrap();
    for seq in 0..5 {
        p.send_pattern_frame(seq, 32).unwrap();
        assert_eq!(
            sub.recv_timeout(T).unwrap().expect("frame").header().seq,
            seq
        );
    }
    drop(p);
    assert!(
        sub.recv_timeout(Duration::from_millis(100))
            .unwrap()
            .is_none()
    );
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 64).unwrap();
    p.send_pattern_frame(0, 32).unwrap();
    let f = sub
        .recv_timeout(T)
        .unwrap()
        .expect("frame from the new publisher");
    assert_eq!(f.header().seq, 0);
    assert!(f.after_restart());
    assert_eq!(sub.restarts(), 1);
    assert_eq!(sub.lost(), 0);
}

fn spawn_child(domain: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["child_publisher", "--exact", "--ignored", "--nocapture"])
        .env("PANOPTES_TEST_CHILD_DOMAIN", domain)
        .spawn()
        .unwrap()
}

/// A publisher process killed with SIGKILL (no cleanup at all) and a new one started: the
/// subscriber keeps its service open and receives from the new publisher.
#[test]
fn reconnects_after_publisher_process_killed() {
    let d = unique_domain("kill");
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut child = spawn_child(&d);
    let o = SubscribeOptions {
        wait_for_service: Some(Duration::from_secs(20)),
        ..opts()
    };
    let mut sub = subscribe_frames(&node, "cam/frames", &o).unwrap();
    let first = sub.recv_timeout(T).unwrap().expect("frame from child 1");
    let id1 = first.publisher_id();
    drop(first);
    child.kill().unwrap();
    child.wait().unwrap();
    // Drain what the dead publisher left.
    while sub
        .recv_timeout(Duration::from_millis(100))
        .unwrap()
        .is_some()
    {}
    let restarts_before = sub.restarts();
    let mut child2 = spawn_child(&d);
    let f = sub
        .recv_timeout(Duration::from_secs(20))
        .unwrap()
        .expect("frame from child 2");
    assert_ne!(f.publisher_id(), id1);
    assert_eq!(pattern::check_frame(f.header().seq, f.data()), None);
    drop(f);
    assert_eq!(sub.restarts(), restarts_before + 1);
    child2.kill().unwrap();
    child2.wait().unwrap();
}

/// The publisher of `reconnects_after_publisher_process_killed` (runs only as its child).
#[test]
#[ignore = "child process of reconnects_after_publisher_process_killed"]
fn child_publisher() {
    let Ok(d) = std::env::var("PANOPTES_TEST_CHILD_DOMAIN") else {
        return;
    };
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 0, 64).unwrap();
    let start = Instant::now();
    let mut seq = 0;
    while start.elapsed() < Duration::from_secs(60) {
        p.send_pattern_frame(seq, 32).unwrap();
        seq += 1;
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn status_report_is_fetched() {
    let d = unique_domain("st");
    let report = StatusReport {
        version: "9.9.9".into(),
        pid: 1234,
        domain: Some(d.clone()),
        uptime_s: 1.5,
        sources: vec![NodeStatus {
            name: "pano".into(),
            kind: "sim".into(),
            state: "running".into(),
            ..Default::default()
        }],
        ..Default::default()
    };
    let node = ipc::node_for("t", Some(&d)).unwrap();
    // History 1: a subscriber that comes later still gets the latest report once the
    // publisher updates its connections (the daemon publishes periodically).
    let (r2, d2) = (report.clone(), d.clone());
    let pub_thread = std::thread::Builder::new()
        .name("status".into())
        .spawn(move || {
            let p = StatusPublisher::create_status(Some(&d2)).unwrap();
            for seq in 0..30 {
                p.send_report(seq, &r2).unwrap();
                std::thread::sleep(Duration::from_millis(50));
            }
        })
        .unwrap();
    let got = fetch_status(&node, T).unwrap();
    assert_eq!(got, report);
    pub_thread.join().unwrap();
    let err = fetch_status(
        &ipc::node_for("t", Some(&unique_domain("st2"))).unwrap(),
        Duration::from_millis(100),
    )
    .unwrap_err();
    assert!(err.to_string().contains("panoptes/daemon/status"), "{err}");
}

#[test]
fn late_subscriber_gets_history_without_a_new_send() {
    let d = unique_domain("hist");
    let p = TestPublisher::<Frames>::create(Some(&d), "panoptes/cam/frames", 1, 4096).unwrap();
    p.send_pattern_frame(0, 100).unwrap();
    let node = ipc::node_for("t", Some(&d)).unwrap();
    let mut sub = subscribe_frames(&node, "cam/frames", &opts()).unwrap();
    // The publisher idles (a slow camera) but keeps its connections fresh.
    let start = Instant::now();
    let mut got = None;
    while got.is_none() && start.elapsed() < Duration::from_secs(2) {
        p.update_connections();
        got = sub
            .recv_timeout(Duration::from_millis(20))
            .unwrap()
            .map(|f| f.header().seq);
    }
    assert_eq!(got, Some(0), "history not delivered without a send");
}
