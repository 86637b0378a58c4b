//! The daemon's sweep reclaims the node of a process killed with SIGKILL.
//!
//! The test re-runs its own binary as the victim: with `PANOPTES_TEST_VICTIM` set, the
//! `victim` test creates an iceoryx2 node in the given domain, says so, and sleeps until it
//! is killed.

use std::io::{BufRead as _, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use panoptes_daemon::cleanup::sweep_dead_nodes;

#[test]
fn victim() {
    if std::env::var_os("PANOPTES_TEST_VICTIM").is_none() {
        return;
    }
    let _node = panoptes_client::ipc::node("victim").expect("node");
    println!("victim-ready");
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
fn a_killed_process_node_is_swept() {
    let domain = format!("sweep-{}", std::process::id());
    let config = panoptes_client::ipc::iceoryx_config_for(Some(&domain)).expect("config");
    let mut child = Command::new(std::env::current_exe().expect("exe"))
        .args(["--exact", "victim", "--nocapture", "--test-threads", "1"])
        .env("PANOPTES_TEST_VICTIM", "1")
        .env("PANOPTES_DOMAIN", &domain)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn victim");
    let stdout = child.stdout.take().expect("stdout");
    let ready = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .any(|l| l.contains("victim-ready"));
    assert!(ready, "the victim never created its node");
    // Alive: nothing to sweep.
    assert_eq!(sweep_dead_nodes(&config), 0);
    child.kill().expect("SIGKILL");
    child.wait().expect("wait");
    assert_eq!(sweep_dead_nodes(&config), 1, "the dead node was not swept");
    assert_eq!(sweep_dead_nodes(&config), 0, "a swept node came back");
}
