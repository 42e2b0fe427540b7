//! Soak: the node fed simulated IMU over loopback at 200 Hz and at 1 kHz for a while (45 s each,
//! `IO_SOAK_SECONDS` for the longer documented run): its memory stays flat, and every message
//! DDS delivers is taken by the pipeline (none dropped by us).

use std::path::Path;
use std::thread;
use std::time::Duration;

use crate::node::node_command;
use crate::player::{Player, imu_at, stop_node};
use inertial_odometry::node::environment::{DiscoveryRange, Environment};

fn seconds() -> f64 {
    std::env::var("IO_SOAK_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(45.0)
}

fn rss_kb(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS")
}

/// The number after `key` in the node's shutdown line.
pub fn logged(log: &str, key: &str) -> u64 {
    let line = log
        .lines()
        .find(|l| l.contains("stopping:"))
        .unwrap_or_else(|| panic!("no shutdown line:\n{log}"));
    let at = line
        .find(key)
        .unwrap_or_else(|| panic!("{key} not in {line}"));
    line[..at]
        .split(|c: char| !c.is_ascii_digit())
        .rfind(|s| !s.is_empty())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before {key} in {line}"))
}

/// The names of a process's threads.
fn thread_names(pid: u32) -> Vec<String> {
    std::fs::read_dir(format!("/proc/{pid}/task"))
        .unwrap()
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("comm")).ok())
        .map(|n| n.trim().to_string())
        .collect()
}

struct Soak {
    /// The node's threads that run its network: rayon's pool and the product helpers.
    inference_threads: Vec<String>,
    published: u64,
    received: u64,
    accepted: u64,
    dropped: u64,
    rss_start_kb: u64,
    rss_end_kb: u64,
    log: String,
}

fn soak(domain: u16, rate: f64, log_path: &Path) -> Soak {
    let messages = imu_at(rate, seconds());
    let node = node_command(domain.into(), log_path, &["--method", "ronin-resnet"], &[])
        .spawn()
        .expect("start the node");
    let env = Environment {
        domain_id: domain,
        range: DiscoveryRange::Localhost,
        security: None,
    };
    let player = Player::new(&env, "soak_player");
    assert!(
        player.wait_for_node(Duration::from_secs(30)),
        "the node did not appear"
    );
    let mut rss_start_kb = None;
    player.play(&messages, |elapsed| {
        // Past start-up (weights loaded, first windows run): the baseline.
        if rss_start_kb.is_none() && elapsed > Duration::from_secs(10) {
            rss_start_kb = Some(rss_kb(node.id()));
        }
    });
    thread::sleep(Duration::from_millis(1500));
    let rss_end_kb = rss_kb(node.id());
    let inference_threads = thread_names(node.id())
        .into_iter()
        .filter(|n| n.starts_with("inference-") || n.starts_with("product-"))
        .collect();
    let log = stop_node(node, log_path);
    player.leave();
    Soak {
        inference_threads,
        published: messages.len() as u64,
        received: logged(&log, "IMU messages"),
        accepted: logged(&log, "accepted"),
        dropped: logged(&log, "dropped"),
        rss_start_kb: rss_start_kb.expect("ran past 10 s"),
        rss_end_kb,
        log,
    }
}

#[test]
#[ignore = "full tier: loopback DDS and the Python peers"]
fn node_memory_stays_flat_and_it_takes_every_sample_at_200_hz_and_1_khz() {
    let _cores = crate::cores_alone();
    let dir = tempfile::tempdir().unwrap();
    println!(
        "rate Hz  seconds  published  received  accepted  dropped  RSS at 10 s kB  RSS at end kB"
    );
    for (domain, rate) in [(66, 200.0), (67, 1000.0)] {
        let s = soak(domain, rate, &dir.path().join(format!("node{domain}.log")));
        println!(
            "{rate:7}  {:7}  {:9}  {:8}  {:8}  {:7}  {:14}  {:13}",
            seconds(),
            s.published,
            s.received,
            s.accepted,
            s.dropped,
            s.rss_start_kb,
            s.rss_end_kb
        );
        // node.threads: 1, so a busy core elsewhere cannot hold a window up (docs/node.md).
        assert_eq!(s.inference_threads, ["inference-0"], "{}", s.log);
        // What DDS delivered, the pipeline took: nothing dropped by the node.
        assert_eq!(s.accepted, s.received, "{}", s.log);
        assert_eq!(s.dropped, 0, "{}", s.log);
        // Loopback best-effort delivery: all of it on an idle machine; a machine busy compiling
        // lost 4 % of the 1 kHz stream in DDS (never in the node, as the asserts above show).
        assert!(
            s.received as f64 >= 0.9 * s.published as f64,
            "{} of {} delivered:\n{}",
            s.received,
            s.published,
            s.log
        );
        // Flat: no growth beyond allocator noise once running.
        assert!(
            s.rss_end_kb < s.rss_start_kb + 16 * 1024,
            "RSS grew from {} to {} kB",
            s.rss_start_kb,
            s.rss_end_kb
        );
    }
}
