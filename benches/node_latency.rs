//! The node's own latency: IMU message received by DDS (its reception stamp, so time queued
//! counts) -> the odometry it completed published (pipeline, velocity source and the DDS
//! write), p50 and p99, per method. `zero` is the node without a network; the networks add
//! their inference.
//!
//! In one process on loopback (ROS_DOMAIN_ID 90 by default): a ros2-client publisher plays
//! a val bag's `/imu` at its recorded rate into `node::run` (on `/imu/data`), as a driver would.
//!
//! `cargo bench --bench node_latency [-- --seconds S] [-- METHOD ...]`; the networks run on the
//! kernel `INERTIAL_ODOMETRY_KERNEL` names, as the node's `--kernel` (default: auto).

use std::thread;
use std::time::{Duration, Instant};

use inertial_odometry::bag::Bag;
use inertial_odometry::msgs::{self, RosMessage};
use inertial_odometry::nets::source::Runner;
use inertial_odometry::node::environment::{DiscoveryRange, Environment};
use inertial_odometry::node::{self, NodeStats};
use inertial_odometry::params::Params;
use inertial_odometry::ros_args::RosArgs;
use ros2_client::qos::History;
use ros2_client::{Context, Name, NodeName, NodeOptions, QosProfile};

const BAG: &str = "../shared/data/tyrex/val/Jakob_Nexus5_Dist_Texting";

fn imu_messages(seconds: f64) -> Vec<(i64, msgs::Imu)> {
    let bag = Bag::open(std::path::Path::new(BAG)).expect("open the val bag");
    let mut out: Vec<(i64, msgs::Imu)> = Vec::new();
    for m in bag.messages() {
        let m = m.expect("read the bag");
        if m.topic() != "/imu" {
            continue;
        }
        let t = m.log_time_ns as i64;
        if out
            .first()
            .is_some_and(|(t0, _)| (t - t0) as f64 * 1e-9 > seconds)
        {
            break;
        }
        out.push((t, msgs::Imu::from_cdr(&m.data).expect("decode Imu")));
    }
    out
}

fn measure(
    method: &str,
    kernel: Runner,
    messages: &[(i64, msgs::Imu)],
    env: Environment,
) -> NodeStats {
    let mut params = Params {
        method: method.parse().expect("a method name"),
        ..Params::default()
    };
    params.inference.kernel = kernel;
    let (stop, stopped) = smol::channel::bounded(1);
    let player_env = env.clone();
    let node = thread::spawn(move || node::run(&params, &RosArgs::default(), env, stopped));

    let context = Context::from_domain_participant(player_env.participant().expect("participant"))
        .expect("context");
    let mut player = context
        .new_node(
            NodeName::new("/", "latency_bench").unwrap(),
            NodeOptions::new(),
        )
        .expect("node");
    // A deep writer history: with keep-last 1, RustDDS overwrites samples not yet sent.
    let qos = QosProfile::subscription_default().history(History::KeepLast { depth: 200 });
    let topic = player
        .create_topic(
            &Name::new("/imu", "data").unwrap(),
            inertial_odometry::node::dds_type::<msgs::Imu>(),
            &qos,
        )
        .expect("topic");
    let publisher = player
        .create_publisher::<msgs::Imu>(&topic, Some(qos))
        .expect("publisher");
    let spinner = player.spinner().expect("spinner");
    let spin = thread::spawn(move || smol::block_on(spinner.spin()));
    smol::block_on(publisher.wait_for_subscription(&player));
    thread::sleep(Duration::from_millis(500));

    let start = Instant::now();
    let first = messages[0].0;
    for (t, imu) in messages {
        let due = start + Duration::from_nanos((t - first) as u64);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            thread::sleep(wait);
        }
        publisher.publish(imu.clone()).expect("publish");
    }
    thread::sleep(Duration::from_millis(500));
    let _ = stop.try_send(());
    let stats = node.join().expect("node thread").expect("node run");
    drop(publisher);
    drop(player);
    let _ = spin.join();
    stats
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let mut seconds = 20.0;
    let mut methods = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seconds" => seconds = it.next().and_then(|s| s.parse().ok()).expect("--seconds S"),
            m => methods.push(m.to_string()),
        }
    }
    if methods.is_empty() {
        methods = ["zero", "pdr", "ronin-resnet", "res2net-cbam"]
            .map(String::from)
            .to_vec();
    }
    let domain = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|d| d.parse().ok())
        .unwrap_or(90);
    let env = Environment {
        domain_id: domain,
        range: DiscoveryRange::Localhost,
        security: None,
    };
    let messages = imu_messages(seconds);
    let kernel = Runner::from_env().expect("a kernel this CPU has");
    println!(
        "node latency, IMU received -> odometry published; {} IMU messages ({seconds} s of {BAG}) at \
         the recorded rate, loopback domain {domain}, {} cores, node.threads {}, kernel {}",
        messages.len(),
        thread::available_parallelism().map_or(1, |n| n.get()),
        Params::default().node.threads,
        kernel
    );
    println!("| method | outputs | p50 ms | p99 ms | dropped IMU |");
    println!("|---|---|---|---|---|");
    for method in &methods {
        let stats = measure(method, kernel, &messages, env.clone());
        let ms = |q: f64| {
            stats
                .latency
                .quantile(q)
                .map_or(f64::NAN, |d| d.as_secs_f64() * 1e3)
        };
        println!(
            "| {method} | {} | {:.3} | {:.3} | {} |",
            stats.latency.count(),
            ms(0.5),
            ms(0.99),
            messages.len() as u64 - stats.imu_messages
        );
    }
}
