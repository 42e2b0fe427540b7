//! The offline driver: streams a bag through the pipeline, once per method, and optionally
//! writes `/odom`, `/path` and a copy of the ground truth to a new bag.
//!
//! It is a thin loop around [`Pipeline`], like the node, so what replay measures is what the node
//! publishes.

use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use crate::bag::{
    Bag, BagError, BagMessage, BagWriter, GROUND_TRUTH_MAX_GAP, Sample, Samples, TopicId, Topics,
};
use crate::eval::{EvalConfig, EvalError, Scored, Scorer};
use crate::imu::ImuSample;
use crate::msgs::{self, RosMessage};
use crate::output::{OutputConfig, Outputs, error_model};
use crate::perturb::{Perturbation, Perturber};
use crate::pipeline::{Counters, Estimate, Pipeline, PipelineConfig};
use crate::uncertainty::NoMeasuredError;
use crate::velocity::{MethodSpec, VelocitySource};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Bag(#[from] BagError),
    #[error(transparent)]
    Output(#[from] NoMeasuredError),
}

/// What a replay runs: one source per method, each in a pipeline set up as the node's would be.
pub struct Setup {
    pub sources: Vec<(MethodSpec, Box<dyn VelocitySource>)>,
    pub pipeline: PipelineConfig,
    /// How the odometry is made: the output bag's, and the twist deviation checked in scoring.
    pub output: OutputConfig,
    /// Applied to the bag's IMU before every pipeline (`eval --perturb`).
    pub perturbation: Option<Perturbation>,
}

/// Where and how to write the output bag.
#[derive(Debug, Clone)]
pub struct OutputOptions {
    pub path: PathBuf,
    pub overwrite: bool,
    pub odom_topic: String,
    /// One estimate's velocity with its own error ([`crate::output::velocity`]).
    pub velocity_topic: String,
    pub path_topic: String,
    /// Written when `output.publish_tf` is on.
    pub tf_topic: String,
}

impl OutputOptions {
    pub fn new(path: &Path, overwrite: bool) -> Self {
        OutputOptions {
            path: path.to_path_buf(),
            overwrite,
            odom_topic: "/odom".into(),
            velocity_topic: "/velocity".into(),
            path_topic: "/path".into(),
            tf_topic: "/tf".into(),
        }
    }
}

/// How a replay scores its runs, and what it keeps of them: each kept item grows with the bag.
#[derive(Debug, Clone, Default)]
pub struct Scoring {
    pub config: EvalConfig,
    /// The aligned frames beside the ground truth (TUM export, plots).
    pub keep_frames: bool,
    /// Every estimate of every method.
    pub keep_estimates: bool,
}

/// One method's replay.
#[derive(Debug, PartialEq)]
pub struct Run {
    pub method: MethodSpec,
    /// Every estimate, when [`Scoring::keep_estimates`] asked for them.
    pub estimates: Vec<Estimate>,
    /// Scored against the bag's ground truth; `None` when the bag has none.
    pub evaluation: Option<Result<Scored, EvalError>>,
}

/// What one replay produced. A damaged bag still yields everything read before the damage.
#[derive(Debug)]
pub struct ReplayResult {
    pub bag: String,
    /// What the IMU went through before the pipelines.
    pub perturbation: Option<Perturbation>,
    pub imu_messages: u64,
    /// IMU stream time covered, s.
    pub imu_duration: f64,
    pub counters: Counters,
    /// One per method, in the order asked.
    pub runs: Vec<Run>,
    /// Ground-truth poses read.
    pub ground_truth_poses: u64,
    /// The output bag, finalised.
    pub output: Option<PathBuf>,
    /// Why reading stopped before the end of the bag.
    pub stopped: Option<BagError>,
    /// `progress` asked to stop (SIGINT): what was read is replayed, scored and written.
    pub interrupted: bool,
}

struct OutputBag {
    writer: BagWriter,
    odom: TopicId,
    velocity: TopicId,
    path: TopicId,
    tf: Option<TopicId>,
    outputs: Outputs,
    ground_truth: Option<TopicId>,
    ground_truth_topic: String,
    /// Ground truth held back until the estimates (window centres, ~0.5 s behind the IMU)
    /// catch up, so the bag is written in time order.
    pending: VecDeque<(u64, Vec<u8>)>,
}

impl OutputBag {
    fn create(options: &OutputOptions, outputs: Outputs, gt_topic: &str) -> Result<Self, BagError> {
        let mut writer = BagWriter::create(&options.path, options.overwrite)?;
        let odom = writer.add_topic(&options.odom_topic, msgs::Odometry::TYPE_NAME)?;
        let velocity = writer.add_topic(
            &options.velocity_topic,
            msgs::TwistWithCovarianceStamped::TYPE_NAME,
        )?;
        let path = writer.add_topic(&options.path_topic, msgs::Path::TYPE_NAME)?;
        let tf = outputs
            .publishes_tf()
            .then(|| writer.add_topic(&options.tf_topic, msgs::TfMessage::TYPE_NAME))
            .transpose()?;
        Ok(OutputBag {
            writer,
            odom,
            velocity,
            path,
            tf,
            outputs,
            ground_truth: None,
            ground_truth_topic: gt_topic.to_string(),
            pending: VecDeque::new(),
        })
    }

    fn copy_ground_truth(&mut self, m: &BagMessage) -> Result<(), BagError> {
        if self.ground_truth.is_none() {
            let id = self
                .writer
                .add_topic(&self.ground_truth_topic, m.type_name())?;
            self.ground_truth = Some(id);
        }
        self.pending.push_back((m.log_time_ns, m.data.clone()));
        Ok(())
    }

    fn flush_ground_truth(&mut self, until_ns: u64) -> Result<(), BagError> {
        let Some(id) = self.ground_truth else {
            return Ok(());
        };
        while let Some((t, _)) = self.pending.front()
            && *t <= until_ns
        {
            if let Some((t, data)) = self.pending.pop_front() {
                self.writer.write_raw(id, t, &data)?;
            }
        }
        Ok(())
    }

    fn write(&mut self, e: &Estimate) -> Result<(), BagError> {
        let t = e.stamp_ns.max(0) as u64;
        self.flush_ground_truth(t)?;
        let published = self.outputs.push(e);
        self.writer.write(self.odom, t, &published.odometry)?;
        self.writer.write(self.velocity, t, &published.velocity)?;
        if let Some(path) = published.path {
            self.writer.write(self.path, t, &path)?;
        }
        if let (Some(id), Some(tf)) = (self.tf, published.tf) {
            self.writer.write(id, t, &tf)?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<PathBuf, BagError> {
        if let Some(path) = self.outputs.flush_path() {
            let t = path.header.stamp.to_nanos() as u64;
            self.writer.write(self.path, t, &path)?;
        }
        self.flush_ground_truth(u64::MAX)?;
        self.writer.finish()
    }
}

/// One method's pipeline and what is made of its estimates.
struct Lane {
    method: MethodSpec,
    pipeline: Pipeline,
    estimates: Vec<Estimate>,
    /// Absent when the bag declares no ground truth to score against.
    scorer: Option<Scorer>,
}

/// State of one replay while the bag streams by.
struct Replayer {
    lanes: Vec<Lane>,
    out: Option<OutputBag>,
    gt_poses: u64,
    imu_span: Option<(i64, i64)>,
    fresh: Vec<Estimate>,
    keep_estimates: bool,
    perturber: Option<Perturber>,
    /// What the perturber let out of the latest sample.
    perturbed: Vec<ImuSample>,
}

impl Replayer {
    fn handle(&mut self, sample: Sample) -> Result<(), BagError> {
        match sample {
            Sample::Imu(s) => self.imu(&s),
            Sample::GroundTruth(pose, m) => {
                self.gt_poses += 1;
                for scorer in self.lanes.iter_mut().filter_map(|l| l.scorer.as_mut()) {
                    scorer.ground_truth(pose);
                }
                self.out
                    .as_mut()
                    .map_or(Ok(()), |o| o.copy_ground_truth(&m))
            }
        }
    }

    fn imu(&mut self, sample: &ImuSample) -> Result<(), BagError> {
        let t = sample.stamp_ns;
        self.imu_span = Some(self.imu_span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        let mut batch = std::mem::take(&mut self.perturbed);
        batch.clear();
        match &mut self.perturber {
            Some(p) => p.push(sample, &mut batch),
            None => batch.push(*sample),
        }
        let pushed = self.push_all(&batch);
        self.perturbed = batch;
        pushed
    }

    fn push_all(&mut self, samples: &[ImuSample]) -> Result<(), BagError> {
        for s in samples {
            self.each_pipeline(|p, out| {
                p.push(s, out);
            })?;
        }
        Ok(())
    }

    /// End of the stream: the samples a perturbation still holds, then the windows still
    /// batched in each pipeline.
    fn finish(&mut self) -> Result<(), BagError> {
        let mut held = Vec::new();
        if let Some(p) = &mut self.perturber {
            p.finish(&mut held);
        }
        self.push_all(&held)?;
        self.each_pipeline(Pipeline::finish)
    }

    /// Runs `step` on every pipeline and routes what it produced: the first method's estimates
    /// to the output bag, and each method's to its scorer.
    fn each_pipeline(
        &mut self,
        mut step: impl FnMut(&mut Pipeline, &mut Vec<Estimate>),
    ) -> Result<(), BagError> {
        for (i, lane) in self.lanes.iter_mut().enumerate() {
            self.fresh.clear();
            step(&mut lane.pipeline, &mut self.fresh);
            if i == 0
                && let Some(out) = &mut self.out
            {
                for e in &self.fresh {
                    out.write(e)?;
                }
            }
            if let Some(scorer) = &mut lane.scorer {
                for e in &self.fresh {
                    scorer.estimate(e);
                }
            }
            if self.keep_estimates {
                lane.estimates.extend_from_slice(&self.fresh);
            }
        }
        Ok(())
    }
}

/// Replays `bag` through one pipeline per method, scoring each against the ground truth as it
/// goes. The output bag, if asked for, carries the first method's odometry. `progress` is called
/// now and then with the messages read so far; `Break` stops reading there, and the part read is
/// finished as if the bag ended.
pub fn replay(
    bag: &Bag,
    topics: &Topics,
    setup: Setup,
    scoring: &Scoring,
    output: Option<&OutputOptions>,
    progress: &mut dyn FnMut(u64) -> ControlFlow<()>,
) -> Result<ReplayResult, ReplayError> {
    let mut samples = Samples::new(bag, topics)?;
    // The output bag carries the first method, with that method's covariance.
    let out = match (output, setup.sources.first()) {
        (Some(o), Some((_, source))) => {
            let model = error_model(source.as_ref(), &setup.output, setup.pipeline.interval_s())?;
            let outputs = Outputs::new(&setup.output, model);
            Some(OutputBag::create(o, outputs, &topics.ground_truth)?)
        }
        _ => None,
    };
    // A ground-truth topic the summary counts no message on will score nothing.
    let scored = bag.topics().is_none_or(|t| {
        t.iter()
            .any(|t| t.name == topics.ground_truth && t.count != Some(0))
    });
    let interval_s = setup.pipeline.interval_s();
    let mut r = Replayer {
        lanes: setup
            .sources
            .into_iter()
            .map(|(method, source)| {
                // The error model the odometry of this source reports, to check it against.
                let model = error_model(source.as_ref(), &setup.output, interval_s).ok();
                Lane {
                    method,
                    scorer: scored.then(|| {
                        Scorer::new(
                            &scoring.config,
                            interval_s,
                            GROUND_TRUTH_MAX_GAP,
                            scoring.keep_frames,
                        )
                        .with_error_model(model)
                    }),
                    pipeline: Pipeline::new(&setup.pipeline, source),
                    estimates: Vec::new(),
                }
            })
            .collect(),
        out,
        gt_poses: 0,
        imu_span: None,
        fresh: Vec::new(),
        keep_estimates: scoring.keep_estimates,
        perturber: setup.perturbation.map(Perturber::new),
        perturbed: Vec::new(),
    };
    let mut stopped = None;
    let mut interrupted = false;
    while let Some(item) = samples.next() {
        if let Err(e) = item.and_then(|s| r.handle(s)) {
            stopped = Some(e);
            break;
        }
        if samples.messages_read() % 1024 == 0 && progress(samples.messages_read()).is_break() {
            interrupted = true;
            break;
        }
    }
    // Even after damage: the windows read before it are still replayed.
    if let Err(e) = r.finish() {
        stopped.get_or_insert(e);
    }
    let imu_messages = match samples.finish() {
        Ok(n) => n,
        Err(e) => {
            if let Some(out) = r.out {
                out.writer.abandon();
            }
            return Err(e.into());
        }
    };
    let counters = r
        .lanes
        .first()
        .map(|l| l.pipeline.counters())
        .unwrap_or_default();
    let output = r.out.map(OutputBag::finish).transpose()?;
    Ok(ReplayResult {
        bag: bag.name(),
        perturbation: setup.perturbation,
        imu_messages,
        imu_duration: r.imu_span.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
        counters,
        runs: r
            .lanes
            .into_iter()
            .map(|l| Run {
                method: l.method,
                estimates: l.estimates,
                evaluation: l.scorer.filter(|_| r.gt_poses > 0).map(Scorer::finish),
            })
            .collect(),
        ground_truth_poses: r.gt_poses,
        output,
        stopped,
        interrupted,
    })
}
