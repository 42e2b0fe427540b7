//! A ros2-client peer of the node, in the test's own process: it plays `sensor_msgs/Imu` on
//! `/imu/data` at the messages' recorded timing and counts the `/odom` it receives. The soak
//! drives the node with it; the SROS2 tests give it an enclave of its own.

use std::path::Path;
use std::process::{Child, Command};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use inertial_odometry::msgs;
use inertial_odometry::node::dds_type;
use inertial_odometry::node::environment::Environment;
use inertial_odometry::sim::{Event, SimConfig, SimError, simulate};
use ros2_client::qos::{History, QosProfile, WhenFull};
use ros2_client::{Context, Name, Node, NodeName, NodeOptions, Publisher, Subscription};

/// Simulated walking IMU at `rate` Hz for `seconds`, with stamp jitter.
pub fn imu_at(rate: f64, seconds: f64) -> Vec<msgs::Imu> {
    let config = SimConfig {
        imu_rate: rate,
        duration: seconds,
        jitter: 0.2 / rate,
        ..SimConfig::default()
    };
    let mut out = Vec::new();
    simulate::<SimError>(&config, |e| {
        if let Event::Imu(m) = e {
            out.push(m);
        }
        Ok(())
    })
    .unwrap();
    out
}

pub struct Player {
    imu: Publisher<msgs::Imu>,
    odom: Subscription<msgs::Odometry>,
    node: Node,
    spin: JoinHandle<()>,
}

impl Player {
    /// Joins `env` (its domain, range and enclave) as node `/name`.
    pub fn new(env: &Environment, name: &str) -> Player {
        let participant = env.participant().expect("a DDS participant");
        let context = Context::from_domain_participant(participant).unwrap();
        let mut node = context
            .new_node(NodeName::new("/", name).unwrap(), NodeOptions::new())
            .unwrap();
        // A deep writer history: with keep-last 1, RustDDS overwrites samples not yet sent.
        let qos = QosProfile::subscription_default().history(History::KeepLast { depth: 1000 });
        let topic = node
            .create_topic(
                &Name::new("/imu", "data").unwrap(),
                dds_type::<msgs::Imu>(),
                &qos,
            )
            .unwrap();
        let imu = node.create_publisher(&topic, Some(qos)).unwrap();
        let reliable = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::DEFAULT)
            .history(History::KeepLast { depth: 1000 });
        let topic = node
            .create_topic(
                &Name::new("/", "odom").unwrap(),
                dds_type::<msgs::Odometry>(),
                &reliable,
            )
            .unwrap();
        let odom = node.create_subscription(&topic, Some(reliable)).unwrap();
        let spinner = node.spinner().unwrap();
        let spin = thread::spawn(move || {
            let _ = smol::block_on(spinner.spin());
        });
        Player {
            imu,
            odom,
            node,
            spin,
        }
    }

    /// Whether the node's `/imu/data` subscription matched within `timeout`.
    pub fn wait_for_node(&self, timeout: Duration) -> bool {
        let matched = smol::block_on(smol::future::or(
            async {
                self.imu.wait_for_subscription(&self.node).await;
                true
            },
            async {
                smol::Timer::after(timeout).await;
                false
            },
        ));
        // Volatile QoS: give the match a moment to settle both ways before the first sample.
        thread::sleep(Duration::from_millis(500));
        matched
    }

    /// Publishes `messages` at their stamps' pace; `each` sees the time since the first.
    pub fn play(&self, messages: &[msgs::Imu], mut each: impl FnMut(Duration)) {
        let start = Instant::now();
        let first = messages[0].header.stamp.to_nanos();
        for m in messages {
            let due = start + Duration::from_nanos((m.header.stamp.to_nanos() - first) as u64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                thread::sleep(wait);
            }
            self.imu.publish(m.clone()).expect("publish");
            each(start.elapsed());
        }
    }

    /// The `/odom` messages received so far and not yet counted.
    pub fn odometry_received(&self) -> usize {
        std::iter::from_fn(|| self.odom.take().ok().flatten()).count()
    }

    pub fn leave(self) {
        drop(self.imu);
        drop(self.odom);
        drop(self.node);
        let _ = self.spin.join();
    }
}

/// SIGTERM to the node, which must exit 0; its log.
pub fn stop_node(mut node: Child, log: &Path) -> String {
    Command::new("kill")
        .args(["-TERM", &node.id().to_string()])
        .status()
        .unwrap();
    let status = node.wait().unwrap();
    let log = std::fs::read_to_string(log).unwrap();
    assert_eq!(status.code(), Some(0), "{log}");
    log
}
