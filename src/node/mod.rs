//! The live driver: a ROS 2 node (ros2-client on RustDDS) that feeds `imu` through the same
//! [`Pipeline`] replay drives and publishes what [`Outputs`] makes of each estimate, so what
//! `eval` measures on a bag is what the node publishes.
//!
//! Stamps are the IMU header stamps (never the wall clock): an odometry message is stamped with
//! the centre of the span its velocity describes, one 1 s window (0.5 s behind the newest IMU)
//! or, under a network's cycled yaw ensemble, the last four windows (0.575 s behind).

pub mod diagnostics;
pub mod environment;
pub mod latency;
pub mod parameters;
pub mod security;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use log::{info, warn};
use ros2_client::qos::{History, QosProfile, WhenFull};
use ros2_client::{
    Context, CreateError, Name, Node, NodeName, NodeOptions, Publisher, Subscription,
};
use smol::channel::Receiver;
use smol::stream::StreamExt;

use crate::imu::ImuSample;
use crate::msgs::{self, RosMessage};
use crate::nets::weights::WeightsError;
use crate::output::{Outputs, error_model};
use crate::params::{DEFAULT_NODE_NAME, Params};
use crate::pipeline::{Counters, Estimate, Outcome, Pipeline};
use crate::ros_args::RosArgs;
use crate::uncertainty::NoMeasuredError;
use diagnostics::{Diagnostics, Thresholds, Totals};
use environment::{DiscoveryRange, Environment, EnvironmentError};
use latency::Latency;

/// The type as DDS names it (`sensor_msgs::msg::dds_::Imu_`): the same structs travel over DDS,
/// which ros2-client serialises with cdr-encoding too.
pub fn dds_type<M: RosMessage>() -> ros2_client::MessageTypeName {
    let (package, name) = M::TYPE_NAME
        .split_once("/msg/")
        .expect("TYPE_NAME is pkg/msg/Type");
    ros2_client::MessageTypeName::new(package, name)
}

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error(transparent)]
    Environment(#[from] EnvironmentError),
    #[error("DDS: {0}")]
    Dds(#[from] CreateError),
    #[error("cannot create the node: {0:?}")]
    Node(ros2_client::NodeCreateError),
    #[error("`{name}` is not a valid ROS name: {reason}")]
    Name { name: String, reason: String },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Output(#[from] NoMeasuredError),
}

/// What a run did, logged at shutdown (and read by the latency benchmark).
#[derive(Debug, Clone, Default)]
pub struct NodeStats {
    pub imu_messages: u64,
    pub counters: Counters,
    pub odometry_published: u64,
    pub paths_published: u64,
    pub publish_errors: u64,
    /// IMU messages DDS delivered that did not decode as sensor_msgs/Imu.
    pub unreadable: u64,
    /// IMU message taken -> the odometry it completed published.
    pub latency: Latency,
}

/// Resolved names: the node's, and its topics after remapping.
#[derive(Debug, Clone, PartialEq)]
pub struct Names {
    pub node: String,
    pub namespace: String,
    pub imu: String,
    pub odom: String,
    pub velocity: String,
    pub path: String,
    pub tf: String,
    pub diagnostics: String,
}

impl Names {
    /// Topic names are relative (`imu/data`, as REP-145 names an IMU's fused output), so `__ns`
    /// moves them; `-r imu/data:=/phone/imu` remaps. All come out absolute (ros2-client would
    /// turn a relative name in `/` into `//odom`).
    pub fn new(ros: &RosArgs) -> Self {
        let node = ros.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME);
        let namespace = ros.namespace.clone().unwrap_or_else(|| "/".into());
        let topic = |name: &str| {
            let remapped = ros.remap(node, name);
            if remapped.starts_with('/') {
                remapped.to_string()
            } else {
                format!("{}/{remapped}", namespace.trim_end_matches('/'))
            }
        };
        Names {
            node: node.to_string(),
            namespace: namespace.clone(),
            imu: topic("imu/data"),
            odom: topic("odom"),
            velocity: topic("velocity"),
            path: topic("path"),
            tf: topic("/tf"),
            diagnostics: topic("/diagnostics"),
        }
    }
}

fn ros_name(name: &str) -> Result<Name, NodeError> {
    Name::parse(name).map_err(|e| NodeError::Name {
        name: name.to_string(),
        reason: format!("{e:?}"),
    })
}

/// Publishers of the node's outputs; a failed write is logged and counted, never fatal.
struct Publishers {
    odom: Publisher<msgs::Odometry>,
    velocity: Publisher<msgs::TwistWithCovarianceStamped>,
    path: Publisher<msgs::Path>,
    tf: Option<Publisher<msgs::TfMessage>>,
    diagnostics: Publisher<msgs::DiagnosticArray>,
}

impl Publishers {
    fn publish(&self, outputs: &mut Outputs, e: &Estimate, stats: &mut NodeStats) {
        let p = outputs.push(e);
        match self.odom.publish(p.odometry) {
            Ok(()) => stats.odometry_published += 1,
            Err(err) => {
                stats.publish_errors += 1;
                warn!("odom not published: {err:?}");
            }
        }
        if let Err(err) = self.velocity.publish(p.velocity) {
            stats.publish_errors += 1;
            warn!("velocity not published: {err:?}");
        }
        if let Some(path) = p.path {
            self.publish_path(path, stats);
        }
        if let (Some(publisher), Some(tf)) = (&self.tf, p.tf)
            && let Err(err) = publisher.publish(tf)
        {
            stats.publish_errors += 1;
            warn!("tf not published: {err:?}");
        }
    }

    fn publish_path(&self, path: msgs::Path, stats: &mut NodeStats) {
        match self.path.publish(path) {
            Ok(()) => stats.paths_published += 1,
            Err(err) => {
                stats.publish_errors += 1;
                warn!("path not published: {err:?}");
            }
        }
    }
}

#[allow(clippy::large_enum_variant)] // one lives at a time, on the stack
enum Event {
    Imu(ros2_client::ReadResult<(msgs::Imu, ros2_client::MessageInfo)>),
    /// A publisher matched the IMU subscription, the first time.
    Matched,
    Idle,
    Stop,
}

/// Drops are logged at most this often, as one line with counts (a NaN storm at 200 Hz must
/// not flood the log).
const DROP_LOG_PERIOD: Duration = Duration::from_secs(1);

/// Without IMU for this long, the path is flushed so subscribers see the trajectory's end.
const IDLE_FLUSH: Duration = Duration::from_secs(1);

/// Runs the node in `env` (usually [`Environment::from_env`]) until `stop` receives (or
/// closes). The velocity source is built first, so a missing weights file fails before anything
/// joins the network.
pub fn run(
    params: &Params,
    ros: &RosArgs,
    env: Environment,
    stop: Receiver<()>,
) -> Result<NodeStats, NodeError> {
    // Before the weights load: compiling them uses the pool too, and fixes its size.
    size_threads(params.node.threads);
    let source = params.source(&params.method.into())?;
    let model = error_model(
        source.as_ref(),
        &params.output,
        params.pipeline.interval_s(),
    )?;
    let outputs = Outputs::new(&params.output, model);
    let pipeline = Pipeline::new(&params.pipeline, source);
    let names = Names::new(ros);
    let (context, mut node) = join(params, &names, &env)?;
    let (imu, publishers) = endpoints(&mut node, params, &names)?;
    // The spinner serves discovery and the parameter services on its own thread, so they
    // answer while the network runs.
    let spinner = node.spinner()?;
    let spin_thread = std::thread::spawn(move || smol::block_on(spinner.spin()));
    info!(
        "{} on domain {} ({:?}, {}): {} ({}) -> {}, {}, {}; method {}{}, window error {}, \
         position drift {:.4} m^2/s + {:.4} s * speed^2",
        node.fully_qualified_name(),
        env.domain_id,
        env.range,
        env.security
            .as_ref()
            .map_or("unsecured".to_string(), |f| format!(
                "SROS2 enclave {}",
                f.display()
            )),
        names.imu,
        msgs::Imu::TYPE_NAME,
        names.odom,
        names.velocity,
        names.path,
        params.method,
        params
            .weights
            .of(&params.method.into())
            .map_or(String::new(), |w| format!(" ({})", w.display())),
        outputs.model().window.map_or_else(
            || format!("{:.3} m/s", outputs.model().twist_std),
            |w| format!(
                "sqrt({:.3}^2 + ({:.3} v)^2 + ({:.2} spread)^2) m/s",
                w.floor, w.speed, w.spread
            )
        ),
        outputs.model().drift.rate,
        outputs.model().drift.speed,
    );
    let warning_period = Duration::from_secs_f64(params.node.no_imu_warning_period);
    let diagnostics = Diagnostics::new(
        &node.fully_qualified_name(),
        params.method.name(),
        Thresholds {
            min_rate_hz: params.node.min_input_rate,
            // One output period: a node slower than that falls behind its input.
            max_latency: Duration::from_secs_f64(params.pipeline.interval_s()),
            silence: warning_period,
        },
        Duration::from_secs_f64(params.node.diagnostics_period),
    );
    let base_frame = params.output.base_frame.clone();
    let mut driver = Driver::new(pipeline, outputs, publishers, diagnostics, base_frame);
    serve(&mut driver, &imu, &node, &names.imu, warning_period, stop);
    let stats = driver.finish();
    info!("stopping: {}", stats.summary());
    // Dropping the node stops its spinner. The participant goes last: the spinner's parameter
    // services unregister from it as they drop, and a participant already gone logged one
    // `Cannot remove Reader/Writer` error for each of them.
    drop(imu);
    drop(node);
    let _ = spin_thread.join();
    drop(context);
    Ok(stats)
}

/// The node on the network in `env`, its parameters declared and read-only: a set is refused,
/// with the reason a restart with that value would fail, or else how to restart with it; and
/// the context that holds its participant.
fn join(params: &Params, names: &Names, env: &Environment) -> Result<(Context, Node), NodeError> {
    if env.range == DiscoveryRange::Off {
        warn!(
            "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF: RustDDS cannot disable discovery; running on \
             loopback only (as LOCALHOST)"
        );
    }
    let context = Context::from_domain_participant(env.participant()?)?;
    let node_name = NodeName::new(&names.namespace, &names.node).map_err(|e| NodeError::Name {
        name: format!("{}/{}", names.namespace, names.node),
        reason: format!("{e:?}"),
    })?;
    // Declaring goes through the validator too: only changes after start-up are refused.
    let started_up = Arc::new(AtomicBool::new(false));
    let declared = started_up.clone();
    let running = params.clone();
    let mut options = NodeOptions::new()
        .enable_rosout(true)
        .parameter_validator(Box::new(move |name, value| {
            if !declared.load(Ordering::Relaxed) {
                return Ok(());
            }
            Err(parameters::refusal(&running, name, value))
        }));
    for (name, value) in parameters::declared(params) {
        options = options.declare_parameter(&name, value);
    }
    let node = context
        .new_node(node_name, options)
        .map_err(NodeError::Node)?;
    started_up.store(true, Ordering::Relaxed);
    Ok((context, node))
}

/// The `imu` subscription (sensor-data QoS) and the output publishers (reliable).
fn endpoints(
    node: &mut Node,
    params: &Params,
    names: &Names,
) -> Result<(Subscription<msgs::Imu>, Publishers), NodeError> {
    let node_config = &params.node;
    let sensor_qos = QosProfile::subscription_default().history(History::KeepLast {
        depth: node_config.imu_queue_depth.max(1),
    });
    let reliable = |depth: usize| {
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::DEFAULT)
            .history(History::KeepLast {
                depth: depth.max(1),
            })
    };
    let imu_topic =
        node.create_topic(&ros_name(&names.imu)?, dds_type::<msgs::Imu>(), &sensor_qos)?;
    let imu = node.create_subscription::<msgs::Imu>(&imu_topic, Some(sensor_qos))?;
    let publisher = |name: &str, qos: QosProfile, type_name| -> Result<_, NodeError> {
        let topic = node.create_topic(&ros_name(name)?, type_name, &qos)?;
        Ok((topic, qos))
    };
    let (odom_topic, odom_qos) = publisher(
        &names.odom,
        reliable(node_config.odom_queue_depth),
        dds_type::<msgs::Odometry>(),
    )?;
    let (velocity_topic, velocity_qos) = publisher(
        &names.velocity,
        reliable(node_config.odom_queue_depth),
        dds_type::<msgs::TwistWithCovarianceStamped>(),
    )?;
    let (path_topic, path_qos) = publisher(&names.path, reliable(2), dds_type::<msgs::Path>())?;
    let (diagnostics_topic, diagnostics_qos) = publisher(
        &names.diagnostics,
        reliable(10),
        dds_type::<msgs::DiagnosticArray>(),
    )?;
    let tf = if params.output.publish_tf {
        let (topic, qos) = publisher(&names.tf, reliable(100), dds_type::<msgs::TfMessage>())?;
        Some(node.create_publisher(&topic, Some(qos))?)
    } else {
        None
    };
    let publishers = Publishers {
        odom: node.create_publisher(&odom_topic, Some(odom_qos))?,
        velocity: node.create_publisher(&velocity_topic, Some(velocity_qos))?,
        path: node.create_publisher(&path_topic, Some(path_qos))?,
        tf,
        diagnostics: node.create_publisher(&diagnostics_topic, Some(diagnostics_qos))?,
    };
    Ok((imu, publishers))
}

/// The event loop: each IMU message through `driver`, the path flushed and a missing stream
/// warned about while idle, until `stop`.
fn serve(
    driver: &mut Driver,
    imu: &Subscription<msgs::Imu>,
    node: &Node,
    imu_topic: &str,
    warning_period: Duration,
    stop: Receiver<()>,
) {
    let mut last_imu = Instant::now();
    let mut last_warning = Instant::now();
    // ros2-client logs an error when asked to count the publishers of a subscription none has
    // matched yet, so they are counted only once one has.
    let mut matched = false;
    let mut first_match = Box::pin(imu.wait_for_publisher(node));
    smol::block_on(async {
        let mut stream = std::pin::pin!(imu.async_stream());
        loop {
            let event = smol::future::or(
                async { stream.next().await.map_or(Event::Stop, Event::Imu) },
                smol::future::or(
                    async {
                        // A closed channel stops too: whoever held the sender is gone.
                        let _ = stop.recv().await;
                        Event::Stop
                    },
                    smol::future::or(
                        async {
                            smol::Timer::after(IDLE_FLUSH).await;
                            Event::Idle
                        },
                        async {
                            if matched {
                                std::future::pending::<()>().await;
                            }
                            (&mut first_match).await;
                            Event::Matched
                        },
                    ),
                ),
            )
            .await;
            if driver.diagnostics.due(Instant::now()) {
                driver.report_diagnostics();
            }
            match event {
                Event::Stop => break,
                Event::Imu(Err(e)) => driver.unreadable(imu_topic, &e),
                Event::Matched => matched = true,
                Event::Imu(Ok((msg, _))) => {
                    matched = true;
                    last_imu = Instant::now();
                    driver.imu(&msg, last_imu);
                }
                Event::Idle => {
                    driver.flush_path();
                    let since = last_imu.elapsed();
                    if since >= warning_period && last_warning.elapsed() >= warning_period {
                        last_warning = Instant::now();
                        warn!(
                            "no IMU message on {imu_topic} for {:.0} s ({} publisher(s) matched)",
                            since.as_secs_f64(),
                            if matched {
                                imu.get_publisher_count(node)
                            } else {
                                0
                            }
                        );
                    }
                }
            }
        }
    });
}

impl NodeStats {
    /// One line of what a run did, for the shutdown log.
    fn summary(&self) -> String {
        format!(
            "{} IMU messages ({} unreadable, {} accepted, {} dropped), {} odometry, {} paths, {} \
             publish errors; latency {}",
            self.imu_messages,
            self.unreadable,
            self.counters.accepted,
            self.counters.dropped(),
            self.odometry_published,
            self.paths_published,
            self.publish_errors,
            self.latency.summary()
        )
    }
}

/// Sizes the process's rayon pool, which the networks' matrix products follow; it is sized once
/// per process, so a second node in the same process runs with the first one's.
fn size_threads(threads: usize) {
    let built = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("inference-{i}"))
        .build_global();
    if built.is_err() && threads != 0 && rayon::current_num_threads() != threads {
        warn!(
            "node.threads {threads} not applied: this process already runs {} inference threads",
            rayon::current_num_threads()
        );
    }
}

/// The node's per-message work: pipeline in, messages out, counts and throttled logs.
struct Driver {
    pipeline: Pipeline,
    outputs: Outputs,
    publishers: Publishers,
    diagnostics: Diagnostics,
    stats: NodeStats,
    estimates: Vec<Estimate>,
    /// Counters as of the last drop log line.
    logged: Counters,
    last_drop_log: Instant,
    /// Whether the first message's `frame_id` was compared with `output.base_frame`.
    frame_checked: bool,
    base_frame: String,
    /// Unreadable messages as of the last line about them.
    unreadable_logged: u64,
    last_unreadable_log: Option<Instant>,
}

impl Driver {
    fn new(
        pipeline: Pipeline,
        outputs: Outputs,
        publishers: Publishers,
        diagnostics: Diagnostics,
        base_frame: String,
    ) -> Self {
        Driver {
            pipeline,
            outputs,
            publishers,
            diagnostics,
            stats: NodeStats::default(),
            estimates: Vec::new(),
            logged: Counters::default(),
            last_drop_log: Instant::now(),
            frame_checked: false,
            base_frame,
            unreadable_logged: 0,
            last_unreadable_log: None,
        }
    }

    /// `taken`: when the message left DDS, the start of the latency measured.
    fn imu(&mut self, msg: &msgs::Imu, taken: Instant) {
        self.stats.imu_messages += 1;
        self.diagnostics.imu(taken, &msg.header.frame_id);
        if !self.frame_checked {
            self.frame_checked = true;
            if msg.header.frame_id != self.base_frame {
                info!(
                    "the IMU's frame_id is {:?}: its axes are published as {:?} (output.base_frame; \
                     docs/node.md, Frames)",
                    msg.header.frame_id, self.base_frame
                );
            }
        }
        let outcome = self
            .pipeline
            .push(&ImuSample::from(msg), &mut self.estimates);
        let c = self.pipeline.counters();
        match outcome {
            Outcome::AcceptedAfterGap(seconds) => info!(
                "IMU stamps jump {seconds:.3} s: window restarted, position held (gaps {}, \
                 dropped {})",
                c.gaps,
                c.dropped()
            ),
            Outcome::AcceptedAfterClockJump(seconds) => warn!(
                "IMU stamps went back {seconds:.3} s (clock reset?): stream restarted, position \
                 held, path cleared (clock jumps {})",
                c.clock_jumps
            ),
            _ => {}
        }
        let completed = !self.estimates.is_empty();
        for e in self.estimates.drain(..) {
            self.publishers
                .publish(&mut self.outputs, &e, &mut self.stats);
        }
        if completed {
            let latency = taken.elapsed();
            self.stats.latency.record(latency);
            self.diagnostics.latency(latency);
        }
        if self.pipeline.counters().dropped() > self.logged.dropped()
            && self.last_drop_log.elapsed() >= DROP_LOG_PERIOD
        {
            self.log_drops();
        }
    }

    /// Counts a message that did not decode; logs at most once per [`DROP_LOG_PERIOD`].
    fn unreadable(&mut self, topic: &str, e: &ros2_client::ReadError) {
        self.stats.unreadable += 1;
        if self
            .last_unreadable_log
            .is_none_or(|t| t.elapsed() >= DROP_LOG_PERIOD)
        {
            warn!(
                "{topic}: {} unreadable message(s) skipped ({} in all), latest: {e:?}",
                self.stats.unreadable - self.unreadable_logged,
                self.stats.unreadable
            );
            self.unreadable_logged = self.stats.unreadable;
            self.last_unreadable_log = Some(Instant::now());
        }
    }

    fn report_diagnostics(&mut self) {
        let totals = Totals {
            imu_messages: self.stats.imu_messages,
            unreadable: self.stats.unreadable,
            counters: self.pipeline.counters(),
            odometry_published: self.stats.odometry_published,
            publish_errors: self.stats.publish_errors,
        };
        let wall_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        let report = self.diagnostics.report(totals, Instant::now(), wall_ns);
        if let Err(err) = self.publishers.diagnostics.publish(report) {
            self.stats.publish_errors += 1;
            warn!("diagnostics not published: {err:?}");
        }
    }

    fn flush_path(&mut self) {
        if let Some(path) = self.outputs.flush_path() {
            self.publishers.publish_path(path, &mut self.stats);
        }
    }

    fn log_drops(&mut self) {
        let (now, before) = (self.pipeline.counters(), self.logged);
        warn!(
            "dropped {} IMU samples (non-finite {}, no orientation {}, out of order {}); {} in \
             all",
            now.dropped() - before.dropped(),
            now.non_finite - before.non_finite,
            now.no_orientation - before.no_orientation,
            now.out_of_order - before.out_of_order,
            now.dropped()
        );
        self.logged = now;
        self.last_drop_log = Instant::now();
    }

    fn finish(mut self) -> NodeStats {
        self.flush_path();
        if self.pipeline.counters().dropped() > self.logged.dropped() {
            self.log_drops();
        }
        self.stats.counters = self.pipeline.counters();
        self.stats
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_names_follow_namespace_and_remaps() {
        let args = |s: &str| s.split_whitespace().map(String::from).collect::<Vec<_>>();
        let (_, ros) = RosArgs::split(&args("--ros-args")).unwrap();
        let n = Names::new(&ros);
        assert_eq!(
            (
                n.node.as_str(),
                n.imu.as_str(),
                n.odom.as_str(),
                n.tf.as_str()
            ),
            ("inertial_odometry", "/imu/data", "/odom", "/tf")
        );
        let (_, ros) = RosArgs::split(&args(
            "--ros-args -r __ns:=/walker -r __node:=io -r imu/data:=/phone/imu -r io:path:=trail",
        ))
        .unwrap();
        let n = Names::new(&ros);
        assert_eq!(n.namespace, "/walker");
        assert_eq!(n.imu, "/phone/imu");
        assert_eq!(n.odom, "/walker/odom");
        assert_eq!(n.velocity, "/walker/velocity");
        assert_eq!(n.path, "/walker/trail");
        assert_eq!(n.tf, "/tf", "tf stays global");
    }
}
