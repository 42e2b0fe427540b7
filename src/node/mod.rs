//! The live driver: a ROS 2 node (ros2-client on RustDDS) that feeds `imu` through the same
//! [`Pipeline`] replay drives and publishes what [`Outputs`] makes of each estimate, so what
//! `eval` measures on a bag is what the node publishes.
//!
//! One node serves one stream, or one per namespace of `node.inputs` (a crowd of phones): each
//! has its own pipeline, outputs and status, and their due windows run through one shared
//! network in one batch ([`Pipeline::finish_pooled`]), which gives each what it would get alone.
//!
//! Stamps are the IMU header stamps (never the wall clock): an odometry message is stamped with
//! the centre of the span its velocity describes, one 1 s window (0.5 s behind the newest IMU)
//! or, under a network's cycled yaw ensemble, the last four windows (0.575 s behind).

pub mod diagnostics;
pub mod environment;
pub mod latency;
pub mod parameters;
pub mod security;
mod stream;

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

use crate::msgs::{self, RosMessage};
use crate::nets::weights::WeightsError;
use crate::output::{Outputs, error_model};
use crate::params::{DEFAULT_NODE_NAME, Params};
use crate::pipeline::{Counters, Estimate, Pipeline};
use crate::ros_args::RosArgs;
use crate::uncertainty::NoMeasuredError;
use crate::velocity::VelocitySource;
use diagnostics::{Diagnostics, Thresholds};
use environment::{DiscoveryRange, Environment, EnvironmentError};
use latency::Latency;
use stream::{Publishers, Shared, Stream};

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
    /// IMU message received by DDS -> the odometry it completed published.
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
        Self::of_stream(ros, None)
    }

    /// The names of one stream of `node.inputs`: its topics under `stream/`, remapped by those
    /// names (`-r alice/imu/data:=/phones/a`).
    pub fn of_stream(ros: &RosArgs, stream: Option<&str>) -> Self {
        let node = ros.node_name.as_deref().unwrap_or(DEFAULT_NODE_NAME);
        let namespace = ros.namespace.clone().unwrap_or_else(|| "/".into());
        let topic = |name: &str| {
            let name = match stream {
                Some(stream) if !name.starts_with('/') => format!("{stream}/{name}"),
                _ => name.to_string(),
            };
            let remapped = ros.remap(node, &name);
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

/// What the event loop waits for.
#[allow(clippy::large_enum_variant)] // one lives at a time, on the stack
enum Event {
    /// A message of stream `.0`.
    Imu(
        usize,
        ros2_client::ReadResult<(msgs::Imu, ros2_client::MessageInfo)>,
    ),
    /// A publisher matched stream `.0`'s subscription, the first time.
    Matched(usize),
    /// A deadline: a batch's gather time, or the next look at silent streams.
    Tick,
    Stop,
}

/// Without IMU for this long, a stream's path is flushed so subscribers see the trajectory's
/// end; it no longer holds a batch back for its windows either.
const IDLE_FLUSH: Duration = Duration::from_secs(1);

/// How often silent streams, warnings and `/diagnostics` are looked at.
const HOUSEKEEPING: Duration = Duration::from_millis(100);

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
    let first = params.source(&params.method.into())?;
    let model = error_model(first.as_ref(), &params.output, params.pipeline.interval_s())?;
    // One copy of a network serves every stream (and their pooled batches); a source with
    // state of its own (PDR) is built per stream.
    let shared_source = first.share();
    let inputs: Vec<Option<&str>> = if params.node.inputs.is_empty() {
        vec![None]
    } else {
        params
            .node
            .inputs
            .iter()
            .map(|s| Some(s.as_str()))
            .collect()
    };
    let (context, mut node) = join(params, &Names::new(ros), &env)?;
    let shared = shared_endpoints(&mut node, params, &Names::new(ros))?;
    let mut first = Some(first);
    let mut subscriptions = Vec::new();
    let mut streams = Vec::new();
    for input in &inputs {
        let names = Names::of_stream(ros, *input);
        let source = match (first.take(), &shared_source) {
            (Some(source), _) => source,
            (None, Some(shared)) => shared.share().expect("a shared source shares again"),
            (None, None) => params.source(&params.method.into())?,
        };
        let mut output = params.output.clone();
        if let Some(stream) = input {
            output.odom_frame = format!("{stream}/{}", output.odom_frame);
            output.base_frame = format!("{stream}/{}", output.base_frame);
        }
        let (imu, publishers) = endpoints(&mut node, params, &names)?;
        let diagnostics = Diagnostics::new(
            &match input {
                Some(stream) => format!("{}/{stream}", node.fully_qualified_name()),
                None => node.fully_qualified_name(),
            },
            params.method.name(),
            Thresholds {
                min_rate_hz: params.node.min_input_rate,
                // One output period: a node slower than that falls behind its input.
                max_latency: Duration::from_secs_f64(params.pipeline.interval_s()),
                silence: Duration::from_secs_f64(params.node.no_imu_warning_period),
            },
            Duration::from_secs_f64(params.node.diagnostics_period),
        );
        info!(
            "{} ({}) -> {}, {}, {}; frames {} -> {}",
            names.imu,
            msgs::Imu::TYPE_NAME,
            names.odom,
            names.velocity,
            names.path,
            output.odom_frame,
            output.base_frame
        );
        streams.push(Stream::new(
            Pipeline::new(&params.pipeline, source),
            Outputs::new(&output, model),
            publishers,
            diagnostics,
            names.imu.clone(),
            output.base_frame.clone(),
        ));
        subscriptions.push(imu);
    }
    // The spinner serves discovery and the parameter services on its own thread, so they
    // answer while the network runs.
    let spinner = node.spinner()?;
    let spin_thread = std::thread::spawn(move || smol::block_on(spinner.spin()));
    info!(
        "{} on domain {} ({:?}, {}): {} stream(s), gather time {} s; method {}{}, window error \
         {}, position drift {:.4} m^2/s + {:.4} s * speed^2",
        node.fully_qualified_name(),
        env.domain_id,
        env.range,
        env.security
            .as_ref()
            .map_or("unsecured".to_string(), |f| format!(
                "SROS2 enclave {}",
                f.display()
            )),
        streams.len(),
        params.node.gather_time,
        params.method,
        params
            .weights
            .of(&params.method.into())
            .map_or(String::new(), |w| format!(" ({})", w.display())),
        model.window.map_or_else(
            || format!("{:.3} m/s", model.twist_std),
            |w| format!(
                "sqrt({:.3}^2 + ({:.3} v)^2 + ({:.2} spread)^2) m/s",
                w.floor, w.speed, w.spread
            )
        ),
        model.drift.rate,
        model.drift.speed,
    );
    let mut crowd = Crowd {
        streams,
        source: shared_source,
        shared,
        gather: Duration::from_secs_f64(params.node.gather_time),
        warning_period: Duration::from_secs_f64(params.node.no_imu_warning_period),
        started: Instant::now(),
    };
    serve(&mut crowd, &subscriptions, &node, stop);
    let stats = crowd.finish();
    info!("stopping: {}", stats.summary());
    // Dropping the node stops its spinner. The participant goes last: the spinner's parameter
    // services unregister from it as they drop, and a participant already gone logged one
    // `Cannot remove Reader/Writer` error for each of them.
    drop(subscriptions);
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

fn reliable(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .history(History::KeepLast {
            depth: depth.max(1),
        })
}

fn publisher<M: RosMessage + serde::Serialize>(
    node: &mut Node,
    name: &str,
    qos: QosProfile,
) -> Result<Publisher<M>, NodeError> {
    let topic = node.create_topic(&ros_name(name)?, dds_type::<M>(), &qos)?;
    Ok(node.create_publisher(&topic, Some(qos))?)
}

/// A stream's `imu` subscription (sensor-data QoS) and output publishers (reliable).
fn endpoints(
    node: &mut Node,
    params: &Params,
    names: &Names,
) -> Result<(Subscription<msgs::Imu>, Publishers), NodeError> {
    let node_config = &params.node;
    let sensor_qos = QosProfile::subscription_default().history(History::KeepLast {
        depth: node_config.imu_queue_depth.max(1),
    });
    let imu_topic =
        node.create_topic(&ros_name(&names.imu)?, dds_type::<msgs::Imu>(), &sensor_qos)?;
    let imu = node.create_subscription::<msgs::Imu>(&imu_topic, Some(sensor_qos))?;
    let publishers = Publishers {
        odom: publisher(node, &names.odom, reliable(node_config.odom_queue_depth))?,
        velocity: publisher(
            node,
            &names.velocity,
            reliable(node_config.odom_queue_depth),
        )?,
        path: publisher(node, &names.path, reliable(2))?,
    };
    Ok((imu, publishers))
}

/// The publishers the streams share: `/diagnostics`, and `/tf` when on.
fn shared_endpoints(node: &mut Node, params: &Params, names: &Names) -> Result<Shared, NodeError> {
    Ok(Shared {
        tf: if params.output.publish_tf {
            Some(publisher(node, &names.tf, reliable(100))?)
        } else {
            None
        },
        diagnostics: publisher(node, &names.diagnostics, reliable(10))?,
    })
}

/// The streams of one node and what they share: the network their windows run through, in
/// batches gathered over `gather`, and the `/tf` and `/diagnostics` publishers.
struct Crowd {
    streams: Vec<Stream>,
    /// The source every stream's windows run through together; `None` for one with state of
    /// its own per stream (PDR), which each stream runs alone.
    source: Option<Box<dyn VelocitySource>>,
    shared: Shared,
    gather: Duration,
    warning_period: Duration,
    started: Instant,
}

impl Crowd {
    /// When the waiting windows run: at once when every live stream has one waiting (a single
    /// stream never waits) or the gather time is 0, else `gather` after the oldest came due.
    fn batch_due(&self, now: Instant) -> Option<Instant> {
        let oldest = self
            .streams
            .iter()
            .filter_map(Stream::waiting_since)
            .min()?;
        let live = |s: &Stream| {
            s.last_imu
                .is_some_and(|t| now.duration_since(t) < IDLE_FLUSH)
        };
        let everyone = self
            .streams
            .iter()
            .filter(|s| live(s))
            .all(|s| s.pipeline.waiting() > 0);
        Some(if everyone { now } else { oldest + self.gather })
    }

    /// Runs every waiting window, pooled through the shared source, and publishes them.
    fn run_waiting(&mut self) {
        match &mut self.source {
            Some(source) => {
                let mut waiting: Vec<(&mut Pipeline, &mut Vec<Estimate>)> = self
                    .streams
                    .iter_mut()
                    .filter(|s| s.pipeline.waiting() > 0)
                    .map(|s| (&mut s.pipeline, &mut s.estimates))
                    .collect();
                Pipeline::finish_pooled(source.as_mut(), &mut waiting);
            }
            None => {
                for s in &mut self.streams {
                    s.pipeline.finish(&mut s.estimates);
                }
            }
        }
        for s in &mut self.streams {
            if !s.estimates.is_empty() {
                s.publish(&self.shared);
            }
        }
    }

    /// Reports, flushes the paths of streams gone quiet and warns about silent ones.
    fn housekeeping(
        &mut self,
        now: Instant,
        subscriptions: &[Subscription<msgs::Imu>],
        node: &Node,
    ) {
        for (s, imu) in self.streams.iter_mut().zip(subscriptions) {
            if s.diagnostics.due(now) {
                s.report_diagnostics(&self.shared);
            }
            let since = now.duration_since(s.last_imu.unwrap_or(self.started));
            if since >= IDLE_FLUSH {
                s.flush_path();
            }
            if since >= self.warning_period
                && now.duration_since(s.last_warning) >= self.warning_period
            {
                s.last_warning = now;
                // ros2-client logs an error when asked to count the publishers of a
                // subscription none has matched yet, so they are counted only once one has.
                warn!(
                    "no IMU message on {} for {:.0} s ({} publisher(s) matched)",
                    s.topic,
                    since.as_secs_f64(),
                    if s.matched {
                        imu.get_publisher_count(node)
                    } else {
                        0
                    }
                );
            }
        }
    }

    /// Takes one event; false to stop.
    fn handle(&mut self, event: Event) -> bool {
        match event {
            Event::Stop => return false,
            Event::Imu(i, Ok((msg, info))) => {
                let arrived = arrival(&info, Instant::now());
                self.streams[i].imu(&msg, arrived, &self.shared);
            }
            Event::Imu(i, Err(e)) => self.streams[i].unreadable(&e),
            Event::Matched(i) => self.streams[i].matched = true,
            Event::Tick => {}
        }
        true
    }

    /// Every stream's last windows run and published; the node's totals.
    fn finish(self) -> NodeStats {
        let shared = &self.shared;
        let mut all = NodeStats::default();
        let several = self.streams.len() > 1;
        for s in self.streams {
            let topic = s.topic.clone();
            let stats = s.finish(shared);
            if several {
                info!("{topic}: {}", stats.summary());
            }
            all.add(&stats);
        }
        all
    }
}

/// When DDS received a message (its reception stamp, on the wall clock), on the monotonic
/// clock: where the latency measured starts, so the time it queued behind a batch counts.
fn arrival(info: &ros2_client::MessageInfo, now: Instant) -> Instant {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    info.received_timestamp()
        .and_then(|t| u64::try_from(wall - t.to_nanos()).ok())
        .and_then(|ago| now.checked_sub(Duration::from_nanos(ago)))
        .unwrap_or(now)
}

/// The event loop: each stream's messages through its pipeline, batches run when due, quiet
/// streams' paths flushed and silent ones warned about, until `stop`. One task a subscription
/// forwards its messages to the loop, which tells the streams apart by index.
fn serve(
    crowd: &mut Crowd,
    subscriptions: &[Subscription<msgs::Imu>],
    node: &Node,
    stop: Receiver<()>,
) {
    let tasks = smol::LocalExecutor::new();
    let depth: usize = subscriptions.len() * 64;
    let (events, received) = smol::channel::bounded(depth);
    for (i, imu) in subscriptions.iter().enumerate() {
        let to_loop = events.clone();
        tasks
            .spawn(async move {
                let mut stream = std::pin::pin!(imu.async_stream());
                while let Some(m) = stream.next().await {
                    if to_loop.send(Event::Imu(i, m)).await.is_err() {
                        break;
                    }
                }
            })
            .detach();
        let to_loop = events.clone();
        tasks
            .spawn(async move {
                imu.wait_for_publisher(node).await;
                let _ = to_loop.send(Event::Matched(i)).await;
            })
            .detach();
    }
    drop(events);
    let mut next_housekeeping = Instant::now();
    smol::block_on(tasks.run(async {
        loop {
            let now = Instant::now();
            let deadline = crowd
                .batch_due(now)
                .map_or(next_housekeeping, |due| due.min(next_housekeeping));
            let event = smol::future::or(
                async { received.recv().await.unwrap_or(Event::Stop) },
                smol::future::or(
                    async {
                        // A closed channel stops too: whoever held the sender is gone.
                        let _ = stop.recv().await;
                        Event::Stop
                    },
                    async {
                        smol::Timer::at(deadline).await;
                        Event::Tick
                    },
                ),
            )
            .await;
            if !crowd.handle(event) {
                break;
            }
            // Whatever else came meanwhile (the forwarding tasks run on this yield) is taken
            // before a batch runs, so that a busy node runs it all in one batch.
            smol::future::yield_now().await;
            let mut stopped = false;
            while let Ok(event) = received.try_recv() {
                stopped |= !crowd.handle(event);
            }
            if stopped {
                break;
            }
            let now = Instant::now();
            if crowd.batch_due(now).is_some_and(|due| due <= now) {
                crowd.run_waiting();
            }
            if now >= next_housekeeping {
                crowd.housekeeping(now, subscriptions, node);
                next_housekeeping = now + HOUSEKEEPING;
            }
        }
    }));
}

impl NodeStats {
    /// Adds another stream's.
    fn add(&mut self, other: &NodeStats) {
        self.imu_messages += other.imu_messages;
        self.counters.add(&other.counters);
        self.odometry_published += other.odometry_published;
        self.paths_published += other.paths_published;
        self.publish_errors += other.publish_errors;
        self.unreadable += other.unreadable;
        self.latency.merge(&other.latency);
    }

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
