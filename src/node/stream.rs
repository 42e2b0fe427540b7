//! One input stream of the node (one phone): its pipeline, its outputs and their publishers, its
//! `/diagnostics` status, counts and throttled logs. A stream that stops or sends bad samples
//! touches only its own state.

use std::time::{Duration, Instant};

use log::{info, warn};
use ros2_client::Publisher;

use crate::imu::ImuSample;
use crate::msgs;
use crate::output::Outputs;
use crate::pipeline::{Counters, Estimate, Outcome, Pipeline};

use super::NodeStats;
use super::diagnostics::{Diagnostics, Totals};

/// Drops are logged at most this often, as one line with counts (a NaN storm at 200 Hz must
/// not flood the log).
const DROP_LOG_PERIOD: Duration = Duration::from_secs(1);

/// A stream's own publishers; a failed write is logged and counted, never fatal.
pub struct Publishers {
    pub odom: Publisher<msgs::Odometry>,
    pub velocity: Publisher<msgs::TwistWithCovarianceStamped>,
    pub path: Publisher<msgs::Path>,
}

/// The publishers every stream writes to: `/tf` (when on) and `/diagnostics`.
pub struct Shared {
    pub tf: Option<Publisher<msgs::TfMessage>>,
    pub diagnostics: Publisher<msgs::DiagnosticArray>,
}

pub struct Stream {
    pub pipeline: Pipeline,
    outputs: Outputs,
    publishers: Publishers,
    pub diagnostics: Diagnostics,
    pub stats: NodeStats,
    /// Estimates made and not yet published.
    pub estimates: Vec<Estimate>,
    /// When DDS received each message that completed a waiting window, oldest first: the
    /// latencies recorded once their estimates are published.
    completing: Vec<Instant>,
    /// The IMU topic, for the logs.
    pub topic: String,
    /// The last IMU message's arrival, if any came.
    pub last_imu: Option<Instant>,
    pub last_warning: Instant,
    /// Whether a publisher matched the IMU subscription yet.
    pub matched: bool,
    /// Counters as of the last drop log line.
    logged: Counters,
    last_drop_log: Instant,
    /// Whether the first message's `frame_id` was compared with `base_frame`.
    frame_checked: bool,
    base_frame: String,
    /// Unreadable messages as of the last line about them.
    unreadable_logged: u64,
    last_unreadable_log: Option<Instant>,
}

impl Stream {
    pub fn new(
        pipeline: Pipeline,
        outputs: Outputs,
        publishers: Publishers,
        diagnostics: Diagnostics,
        topic: String,
        base_frame: String,
    ) -> Self {
        let now = Instant::now();
        Stream {
            pipeline,
            outputs,
            publishers,
            diagnostics,
            stats: NodeStats::default(),
            estimates: Vec::new(),
            completing: Vec::new(),
            topic,
            last_imu: None,
            last_warning: now,
            matched: false,
            logged: Counters::default(),
            last_drop_log: now,
            frame_checked: false,
            base_frame,
            unreadable_logged: 0,
            last_unreadable_log: None,
        }
    }

    /// When DDS received the oldest waiting window's message.
    pub fn waiting_since(&self) -> Option<Instant> {
        self.completing.first().copied()
    }

    /// Feeds one message into the pipeline, leaving the windows it completes waiting for
    /// [`publish`](Stream::publish); `arrived`: when DDS received it, the start of the latency
    /// measured.
    pub fn imu(&mut self, msg: &msgs::Imu, arrived: Instant, shared: &Shared) {
        self.stats.imu_messages += 1;
        self.matched = true;
        self.last_imu = Some(arrived);
        self.diagnostics.imu(arrived, &msg.header.frame_id);
        if !self.frame_checked {
            self.frame_checked = true;
            if msg.header.frame_id != self.base_frame {
                info!(
                    "{}: the IMU's frame_id is {:?}: its axes are published as {:?} \
                     (output.base_frame; docs/node.md, Frames)",
                    self.topic, msg.header.frame_id, self.base_frame
                );
            }
        }
        let waiting = self.pipeline.waiting();
        let outcome = self
            .pipeline
            .gather(&ImuSample::from(msg), &mut self.estimates);
        let c = self.pipeline.counters();
        match outcome {
            Outcome::AcceptedAfterGap(seconds) => info!(
                "{}: IMU stamps jump {seconds:.3} s: window restarted, position held (gaps {}, \
                 dropped {})",
                self.topic,
                c.gaps,
                c.dropped()
            ),
            Outcome::AcceptedAfterClockJump(seconds) => warn!(
                "{}: IMU stamps went back {seconds:.3} s (clock reset?): stream restarted, \
                 position held, path cleared (clock jumps {})",
                self.topic, c.clock_jumps
            ),
            _ => {}
        }
        // A restart ran the windows before it: those go out now.
        let flushed = !self.estimates.is_empty();
        if flushed {
            self.publish(shared);
        }
        if self.pipeline.waiting() > if flushed { 0 } else { waiting } {
            self.completing.push(arrived);
        }
        if self.pipeline.counters().dropped() > self.logged.dropped()
            && self.last_drop_log.elapsed() >= DROP_LOG_PERIOD
        {
            self.log_drops();
        }
    }

    /// Publishes the estimates made, and the latency of each message that completed one.
    pub fn publish(&mut self, shared: &Shared) {
        for e in std::mem::take(&mut self.estimates) {
            self.publish_estimate(&e, shared);
        }
        for arrived in self.completing.drain(..) {
            let latency = arrived.elapsed();
            self.stats.latency.record(latency);
            self.diagnostics.latency(latency);
        }
    }

    fn publish_estimate(&mut self, e: &Estimate, shared: &Shared) {
        let p = self.outputs.push(e);
        let stats = &mut self.stats;
        match self.publishers.odom.publish(p.odometry) {
            Ok(()) => stats.odometry_published += 1,
            Err(err) => {
                stats.publish_errors += 1;
                warn!("{}: odom not published: {err:?}", self.topic);
            }
        }
        if let Err(err) = self.publishers.velocity.publish(p.velocity) {
            stats.publish_errors += 1;
            warn!("{}: velocity not published: {err:?}", self.topic);
        }
        if let Some(path) = p.path {
            self.publish_path(path);
        }
        if let (Some(publisher), Some(tf)) = (&shared.tf, p.tf)
            && let Err(err) = publisher.publish(tf)
        {
            self.stats.publish_errors += 1;
            warn!("{}: tf not published: {err:?}", self.topic);
        }
    }

    fn publish_path(&mut self, path: msgs::Path) {
        match self.publishers.path.publish(path) {
            Ok(()) => self.stats.paths_published += 1,
            Err(err) => {
                self.stats.publish_errors += 1;
                warn!("{}: path not published: {err:?}", self.topic);
            }
        }
    }

    /// Counts a message that did not decode; logs at most once per [`DROP_LOG_PERIOD`].
    pub fn unreadable(&mut self, e: &ros2_client::ReadError) {
        self.stats.unreadable += 1;
        if self
            .last_unreadable_log
            .is_none_or(|t| t.elapsed() >= DROP_LOG_PERIOD)
        {
            warn!(
                "{}: {} unreadable message(s) skipped ({} in all), latest: {e:?}",
                self.topic,
                self.stats.unreadable - self.unreadable_logged,
                self.stats.unreadable
            );
            self.unreadable_logged = self.stats.unreadable;
            self.last_unreadable_log = Some(Instant::now());
        }
    }

    pub fn report_diagnostics(&mut self, shared: &Shared) {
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
        if let Err(err) = shared.diagnostics.publish(report) {
            self.stats.publish_errors += 1;
            warn!("diagnostics not published: {err:?}");
        }
    }

    pub fn flush_path(&mut self) {
        if let Some(path) = self.outputs.flush_path() {
            self.publish_path(path);
        }
    }

    fn log_drops(&mut self) {
        let (now, before) = (self.pipeline.counters(), self.logged);
        warn!(
            "{}: dropped {} IMU samples (non-finite {}, no orientation {}, out of order {}); {} \
             in all",
            self.topic,
            now.dropped() - before.dropped(),
            now.non_finite - before.non_finite,
            now.no_orientation - before.no_orientation,
            now.out_of_order - before.out_of_order,
            now.dropped()
        );
        self.logged = now;
        self.last_drop_log = Instant::now();
    }

    /// The windows still waiting run on the stream's own source; what the stream did.
    pub fn finish(mut self, shared: &Shared) -> NodeStats {
        self.pipeline.finish(&mut self.estimates);
        self.publish(shared);
        self.flush_path();
        if self.pipeline.counters().dropped() > self.logged.dropped() {
            self.log_drops();
        }
        self.stats.counters = self.pipeline.counters();
        self.stats
    }
}
