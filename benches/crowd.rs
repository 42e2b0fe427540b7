//! A crowd on one node: N independent 200 Hz IMU streams, each a shared recording looped from
//! its own point and offset in time, played by this process (ros2-client) to the release binary
//! running as its own process with `node.inputs` listing them (`s00/imu/data` ...). For each
//! network and N it reports: published / received / accepted / lost, the node's latency p50 and
//! p99 (IMU message received by DDS -> its odometry published, over every stream), the node's
//! CPU seconds per stream-second while playing (and the player's own CPU, the machine's idle
//! time and the hypervisor's steal, the rest of the machine), its peak RSS, and how late the
//! player ran.
//!
//! ```sh
//! cargo bench --bench crowd -- [--streams 1,4,16,64] [--methods ronin-resnet,res2net-cbam]
//!     [--seconds 60] [--out runs/crowd.json] [--plot docs/crowd.svg] [-p NAME:=VALUE ...]
//! cargo bench --bench crowd -- --replot runs/crowd.json --plot docs/crowd.svg
//! ```
//!
//! `-p` passes a node parameter (`-p node.gather_time:=0.01`); `--replot` redraws a plot from an
//! `--out` file without running anything. Loopback only (domain 92 unless ROS_DOMAIN_ID says
//! otherwise).

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::thread;
use std::time::{Duration, Instant};

use inertial_odometry::bag::Bag;
use inertial_odometry::msgs::{self, RosMessage, Time};
use inertial_odometry::node::dds_type;
use inertial_odometry::node::environment::{DiscoveryRange, Environment};
use plotters::prelude::*;
use ros2_client::qos::History;
use ros2_client::{Context, Name, NodeName, NodeOptions, Publisher, QosProfile};
use serde::{Deserialize, Serialize};

const DATA: &str = "../shared/data/tyrex/val";
const RATE: f64 = 200.0;

/// The val recordings near 200 Hz (the Nexus 5's), each `/imu` resampled onto a 200 Hz grid by
/// holding each sample until the next, as a 200 Hz driver would deliver it.
fn recordings() -> Vec<Vec<msgs::Imu>> {
    let mut bags: Vec<PathBuf> = std::fs::read_dir(DATA)
        .expect("the shared Tyrex val bags")
        .map(|e| e.expect("dir entry").path())
        .collect();
    bags.sort();
    let mut out = Vec::new();
    for path in bags {
        let bag = Bag::open(&path).expect("open a val bag");
        let imu: Vec<(i64, msgs::Imu)> = bag
            .messages()
            .map(|m| m.expect("read a val bag"))
            .filter(|m| m.topic() == "/imu")
            .map(|m| {
                let t = m.log_time_ns as i64;
                (t, msgs::Imu::from_cdr(&m.data).expect("decode Imu"))
            })
            .collect();
        let span = (imu[imu.len() - 1].0 - imu[0].0) as f64 * 1e-9;
        if (imu.len() as f64) < 0.9 * RATE * span {
            continue;
        }
        let mut held = Vec::new();
        let mut j = 0;
        for k in 0..(span * RATE) as i64 {
            let t = imu[0].0 + (k as f64 * 1e9 / RATE) as i64;
            while j + 1 < imu.len() && imu[j + 1].0 <= t {
                j += 1;
            }
            held.push(imu[j].1.clone());
        }
        out.push(held);
    }
    assert!(!out.is_empty(), "no val recording near {RATE} Hz in {DATA}");
    out
}

/// One node run's figures.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Row {
    method: String,
    streams: usize,
    seconds: f64,
    published: u64,
    received: u64,
    accepted: u64,
    lost: i64,
    odometry: u64,
    p50_ms: f64,
    p99_ms: f64,
    /// The node's user + system CPU over the playing, per stream and second played.
    cpu_per_stream_s: f64,
    /// The node's CPU over the playing, in cores.
    node_cores: f64,
    /// This process's (the player's) CPU over the playing, in cores: the rest of the machine.
    player_cores: f64,
    /// The machine's time stolen by the hypervisor over the playing, % of all its CPU time.
    steal_percent: f64,
    /// The machine's idle time over the playing, % of all its CPU time.
    idle_percent: f64,
    peak_rss_kib: u64,
    player_late_max_ms: f64,
    params: Vec<String>,
}

/// The node's user + system CPU so far, s.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).expect("the node's stat");
    // Fields after the command name (which may hold spaces): utime and stime are 14 and 15.
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .unwrap()
        .1
        .split_whitespace()
        .collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    // SAFETY: sysconf reads a constant of the system.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// The machine's CPU time so far from `/proc/stat`'s `cpu` line: (all, idle, steal), in ticks.
fn machine_ticks() -> (f64, f64, f64) {
    let stat = std::fs::read_to_string("/proc/stat").expect("/proc/stat");
    let ticks: Vec<f64> = stat
        .lines()
        .find_map(|l| l.strip_prefix("cpu "))
        .expect("the cpu line")
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    // user nice system idle iowait irq softirq steal (guest time is counted in user already).
    (ticks[..8].iter().sum(), ticks[3] + ticks[4], ticks[7])
}

fn peak_rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .expect("the node's status")
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .expect("VmHWM")
}

/// `what` read off the node's shutdown line (`stopping: N IMU messages (u unreadable, a
/// accepted, ...`).
fn shutdown_figure(line: &str, what: &str) -> f64 {
    let at = line
        .find(what)
        .unwrap_or_else(|| panic!("{what:?} in {line:?}"));
    line[..at]
        .trim_end()
        .rsplit([' ', '('])
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("a number before {what:?} in {line:?}"))
}

fn stop(mut node: Child) {
    // SAFETY: signals our own child.
    unsafe { libc::kill(node.id() as i32, libc::SIGTERM) };
    let deadline = Instant::now() + Duration::from_secs(20);
    while node.try_wait().expect("wait for the node").is_none() {
        if Instant::now() > deadline {
            let _ = node.kill();
            panic!("the node did not stop on SIGTERM");
        }
        thread::sleep(Duration::from_millis(50));
    }
}

fn run(
    method: &str,
    n: usize,
    seconds: f64,
    params: &[String],
    recordings: &[Vec<msgs::Imu>],
    env: &Environment,
    work: &Path,
) -> Row {
    let names: Vec<String> = (0..n).map(|i| format!("s{i:02}")).collect();
    let log = work.join(format!("{method}-{n}.log"));
    let mut command = Command::new(env!("CARGO_BIN_EXE_inertial_odometry"));
    command
        .args(["run", "--method", method, "--ros-args", "-p"])
        .arg(format!("node.inputs:=[{}]", names.join(",")))
        .args(params.iter().flat_map(|p| ["-p", p.as_str()]))
        .env("ROS_DOMAIN_ID", env.domain_id.to_string())
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env_remove("RUST_LOG")
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).expect("the node's log"));
    let node = command.spawn().expect("start the node");

    let context =
        Context::from_domain_participant(env.participant().expect("participant")).expect("context");
    let mut player = context
        .new_node(
            NodeName::new("/", "crowd_player").unwrap(),
            NodeOptions::new(),
        )
        .expect("player node");
    // A deep writer history: with keep-last 1, RustDDS overwrites samples not yet sent.
    let qos = QosProfile::subscription_default().history(History::KeepLast { depth: 1000 });
    let publishers: Vec<Publisher<msgs::Imu>> = names
        .iter()
        .map(|s| {
            let topic = player
                .create_topic(
                    &Name::new(&format!("/{s}/imu"), "data").unwrap(),
                    dds_type::<msgs::Imu>(),
                    &qos,
                )
                .expect("topic");
            player
                .create_publisher(&topic, Some(qos.clone()))
                .expect("publisher")
        })
        .collect();
    let spinner = player.spinner().expect("spinner");
    let spin = thread::spawn(move || smol::block_on(spinner.spin()));
    for p in &publishers {
        let matched = smol::block_on(smol::future::or(
            async {
                p.wait_for_subscription(&player).await;
                true
            },
            async {
                smol::Timer::after(Duration::from_secs(60)).await;
                false
            },
        ));
        assert!(
            matched,
            "the node did not subscribe (log: {})",
            log.display()
        );
    }
    thread::sleep(Duration::from_secs(1));

    // Stream i: recording i mod R from its own point, its messages offset by i / n of the 50 ms
    // between two windows, so windows come due spread over the stride as independent phones'.
    let period_ns = (1e9 / RATE) as u64;
    let stride_ns = 50_000_000u64;
    let total = (seconds * RATE) as u64;
    let mut due: BinaryHeap<Reverse<(u64, usize, u64)>> = (0..n)
        .map(|i| Reverse((i as u64 * stride_ns / n as u64, i, 0)))
        .collect();
    let wall0 = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64;
    let (cpu0, player0) = (cpu_seconds(node.id()), cpu_seconds(std::process::id()));
    let machine0 = machine_ticks();
    let start = Instant::now();
    let (mut published, mut late) = (0u64, Duration::ZERO);
    while let Some(Reverse((at, i, k))) = due.pop() {
        let when = start + Duration::from_nanos(at);
        match when.checked_duration_since(Instant::now()) {
            Some(wait) => thread::sleep(wait),
            None => late = late.max(when.elapsed()),
        }
        let recording = &recordings[i % recordings.len()];
        // Streams that share a recording start 10 s apart in it.
        let from = i / recordings.len() * 2000;
        let mut msg = recording[(from + k as usize) % recording.len()].clone();
        msg.header.stamp = Time::from_nanos(wall0 + (k * period_ns) as i64);
        publishers[i].publish(msg).expect("publish");
        published += 1;
        if k + 1 < total {
            due.push(Reverse((at + period_ns, i, k + 1)));
        }
    }
    let played = start.elapsed().as_secs_f64();
    let cpu = cpu_seconds(node.id()) - cpu0;
    let player_cpu = cpu_seconds(std::process::id()) - player0;
    let machine = machine_ticks();
    let all = machine.0 - machine0.0;
    thread::sleep(Duration::from_secs(2));
    let rss = peak_rss_kib(node.id());
    stop(node);
    drop(publishers);
    drop(player);
    let _ = spin.join();

    let text = std::fs::read_to_string(&log).expect("the node's log");
    let line = text
        .lines()
        .find(|l| l.contains("stopping:"))
        .unwrap_or_else(|| panic!("no shutdown line in {}", log.display()));
    let received = shutdown_figure(line, "IMU messages") as u64;
    let ms = |what: &str| {
        line.split(what)
            .nth(1)
            .and_then(|rest| rest.split_whitespace().next()?.parse().ok())
            .unwrap_or(f64::NAN)
    };
    Row {
        method: method.to_string(),
        streams: n,
        seconds,
        published,
        received,
        accepted: shutdown_figure(line, "accepted") as u64,
        lost: published as i64 - received as i64,
        odometry: shutdown_figure(line, " odometry,") as u64,
        p50_ms: ms("p50 "),
        p99_ms: ms("p99 "),
        cpu_per_stream_s: cpu / (n as f64 * played),
        node_cores: cpu / played,
        player_cores: player_cpu / played,
        steal_percent: 100.0 * (machine.2 - machine0.2) / all,
        idle_percent: 100.0 * (machine.1 - machine0.1) / all,
        peak_rss_kib: rss,
        player_late_max_ms: late.as_secs_f64() * 1e3,
        params: params.to_vec(),
    }
}

/// CPU per stream-second and p99 against N, a line per network.
fn plot(rows: &[Row], path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(path, (960, 400)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, 2));
    let most = rows.iter().map(|r| r.streams).max().unwrap_or(1) as f64;
    let mut methods: Vec<&str> = rows.iter().map(|r| r.method.as_str()).collect();
    methods.dedup();
    type Figure = fn(&Row) -> f64;
    let figures: [(&str, Figure); 2] = [
        ("node CPU s per stream-second (log scale)", |r| {
            r.cpu_per_stream_s
        }),
        ("latency p99, ms (log scale)", |r| r.p99_ms),
    ];
    for (panel, (label, value)) in panels.iter().zip(figures) {
        let top = rows.iter().map(value).fold(0.0, f64::max) * 1.3;
        let bottom = rows.iter().map(value).fold(f64::INFINITY, f64::min) / 1.3;
        let mut chart = ChartBuilder::on(panel)
            .caption(label, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(56)
            .build_cartesian_2d(
                (0.8..most * 1.25).log_scale(),
                (bottom.min(top / 2.0)..top).log_scale(),
            )?;
        chart
            .configure_mesh()
            .x_desc("streams on one node")
            .x_label_formatter(&|v| tick(*v))
            .y_label_formatter(&|v| tick(*v))
            .draw()?;
        for (c, method) in methods.iter().enumerate() {
            let colour = Palette99::pick(c).to_rgba();
            let points: Vec<(f64, f64)> = rows
                .iter()
                .filter(|r| r.method == *method)
                .map(|r| (r.streams as f64, value(r)))
                .collect();
            chart
                .draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))?
                .label(*method)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2))
                });
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// A tick label without the float noise of a log axis (0.30000000000000004).
fn tick(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    let mut streams = vec![1, 4, 16, 64];
    let mut methods = vec!["ronin-resnet".to_string(), "res2net-cbam".to_string()];
    let mut seconds = 60.0;
    let mut out = None;
    let mut svg = None;
    let mut replot = None;
    let mut params = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = || {
            it.next()
                .unwrap_or_else(|| panic!("{a} takes a value"))
                .clone()
        };
        match a.as_str() {
            "--streams" => {
                streams = value()
                    .split(',')
                    .map(|s| s.parse().expect("--streams N,N,..."))
                    .collect()
            }
            "--methods" => methods = value().split(',').map(String::from).collect(),
            "--seconds" => seconds = value().parse().expect("--seconds S"),
            "--out" => out = Some(PathBuf::from(value())),
            "--plot" => svg = Some(PathBuf::from(value())),
            "--replot" => replot = Some(PathBuf::from(value())),
            "-p" => params.push(value()),
            other => panic!("unknown argument {other:?} (see the doc comment of benches/crowd.rs)"),
        }
    }
    if let Some(json) = replot {
        let rows: Vec<Row> = serde_json::from_str(
            &std::fs::read_to_string(&json).expect("read the --replot results"),
        )
        .expect("a crowd bench's --out file");
        let svg = svg.expect("--replot needs --plot FILE");
        plot(&rows, &svg).expect("write the plot");
        println!(
            "{} runs from {} plotted to {}",
            rows.len(),
            json.display(),
            svg.display()
        );
        return;
    }
    let domain = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|d| d.parse().ok())
        .unwrap_or(92);
    let env = Environment {
        domain_id: domain,
        range: DiscoveryRange::Localhost,
        security: None,
    };
    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("crowd-bench");
    std::fs::create_dir_all(&work).unwrap();
    let recordings = recordings();
    println!(
        "crowd on one node: {} recordings looped at {RATE} Hz, {seconds} s a run, loopback domain \
         {domain}, {} cores, params {params:?}",
        recordings.len(),
        thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "| method | streams | published | received | accepted | lost | p50 ms | p99 ms | CPU s \
         per stream-s | node cores | player cores | idle % | steal % | peak RSS MiB | player late ms |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut rows = Vec::new();
    for method in &methods {
        for &n in &streams {
            let r = run(method, n, seconds, &params, &recordings, &env, &work);
            println!(
                "| {} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.4} | {:.2} | {:.2} | {:.1} | {:.2} | {:.0} | \
                 {:.1} |",
                r.method,
                r.streams,
                r.published,
                r.received,
                r.accepted,
                r.lost,
                r.p50_ms,
                r.p99_ms,
                r.cpu_per_stream_s,
                r.node_cores,
                r.player_cores,
                r.idle_percent,
                r.steal_percent,
                r.peak_rss_kib as f64 / 1024.0,
                r.player_late_max_ms
            );
            rows.push(r);
        }
    }
    if let Some(out) = out {
        if let Some(dir) = out.parent() {
            std::fs::create_dir_all(dir).unwrap();
        }
        std::fs::write(&out, serde_json::to_string_pretty(&rows).unwrap()).expect("write --out");
    }
    if let Some(svg) = svg {
        plot(&rows, &svg).expect("plot");
    }
}
