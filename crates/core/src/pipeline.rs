//! The pure pipeline: IMU samples in, velocities and poses out. It knows nothing of DDS or MCAP;
//! the node and the bag replay both drive it, so what replay measures is what the node publishes.

use std::collections::VecDeque;

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::ahrs::AhrsConfig;
use crate::align::AlignedSample;
use crate::imu::{GRAVITY, ImuSample};
use crate::integrate::{Integrator, Travel};
pub use crate::orientation::OrientationSource;
use crate::orientation::Orienter;
use crate::resample::{Continuity, Resampler, Window, Windower};
use crate::velocity::VelocitySource;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// Model rate the input is resampled to, Hz.
    pub rate_hz: f64,
    /// Samples per window (1 s at 200 Hz).
    pub window: usize,
    /// Samples between windows: one velocity every `stride / rate_hz` s.
    pub stride: usize,
    /// A hole in the IMU stamps longer than this ends the window; the stream restarts after it, s.
    pub max_gap: f64,
    /// Windows handed to the velocity source at once. 1 for a live node (no added latency);
    /// replay batches for speed (outputs then come in bursts, same values to float rounding).
    pub batch: usize,
    /// Where each sample's orientation comes from.
    pub orientation_source: OrientationSource,
    /// The built-in AHRS's tuning, for `ahrs` and `auto`.
    pub ahrs: AhrsConfig,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            rate_hz: 200.0,
            window: 200,
            stride: 10,
            max_gap: 0.25,
            batch: 1,
            orientation_source: OrientationSource::Auto,
            ahrs: AhrsConfig::default(),
        }
    }
}

impl PipelineConfig {
    /// The model grid's spacing, ns.
    pub fn period_ns(&self) -> i64 {
        crate::resample::period_ns(self.rate_hz)
    }

    /// The spacing of the estimates, s.
    pub fn interval_s(&self) -> f64 {
        self.stride as f64 / self.rate_hz
    }
}

/// One output of the pipeline: the state at the centre of what one estimate spans, one window
/// or, under a network's cycled yaw ensemble, the last few.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The span's centre, the time this output describes (its ROS stamp).
    pub stamp_ns: i64,
    /// The span's first and last samples.
    pub span_first_ns: i64,
    pub span_last_ns: i64,
    /// Mean horizontal velocity over the span, world (`odom`) frame, m/s.
    pub velocity: Vector2<f64>,
    /// Integrated horizontal position, `odom` frame, m.
    pub position: Vector2<f64>,
    /// Body -> world at the stamp (the game rotation vector).
    pub orientation: UnitQuaternion<f64>,
    /// Path length integrated so far, m.
    pub distance: f64,
    /// The motion integrated so far.
    pub travel: Travel,
    /// Angular velocity at the stamp, body frame, rad/s: the gyro averaged over one stride.
    pub angular_velocity: Vector3<f64>,
    /// How far the velocities of the windows averaged lie apart, per axis, m/s (0 for one
    /// window): a network's cycled yaw turns disagreeing on a stretch it reads poorly.
    pub spread: f64,
}

/// What happened to one pushed sample; drivers log these and count them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    Accepted,
    /// NaN or infinite value in any field.
    DroppedNonFinite,
    /// The message carries no orientation (covariance[0] == -1 or a zero quaternion).
    DroppedNoOrientation,
    /// Stamp not after the previous accepted sample (duplicate or out of order).
    DroppedOutOfOrder,
    /// Accepted after a hole of this many seconds: the window restarted, position held.
    AcceptedAfterGap(f64),
    /// Accepted after the stamps went back this many seconds: restarted as after a hole.
    AcceptedAfterClockJump(f64),
}

impl Outcome {
    /// The stream restarts at this sample: earlier windows are finished, position held.
    fn restarts(self) -> bool {
        matches!(
            self,
            Outcome::AcceptedAfterGap(_) | Outcome::AcceptedAfterClockJump(_)
        )
    }
}

/// Counts of [`Outcome`]s, for the logs and the replay summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub accepted: u64,
    pub non_finite: u64,
    pub no_orientation: u64,
    pub out_of_order: u64,
    pub gaps: u64,
    pub clock_jumps: u64,
    /// Accepted samples whose accelerometer sat at its range (see [`saturated`]).
    pub saturated: u64,
    /// Accepted samples oriented by the built-in AHRS.
    pub ahrs: u64,
}

impl Counters {
    fn count(&mut self, o: Outcome) {
        match o {
            Outcome::Accepted => self.accepted += 1,
            Outcome::AcceptedAfterGap(_) => {
                self.accepted += 1;
                self.gaps += 1;
            }
            Outcome::AcceptedAfterClockJump(_) => {
                self.accepted += 1;
                self.clock_jumps += 1;
            }
            Outcome::DroppedNonFinite => self.non_finite += 1,
            Outcome::DroppedNoOrientation => self.no_orientation += 1,
            Outcome::DroppedOutOfOrder => self.out_of_order += 1,
        }
    }

    pub fn dropped(&self) -> u64 {
        self.non_finite + self.no_orientation + self.out_of_order
    }

    /// Adds `other`'s counts (several streams' totals).
    pub fn add(&mut self, other: &Counters) {
        self.accepted += other.accepted;
        self.non_finite += other.non_finite;
        self.no_orientation += other.no_orientation;
        self.out_of_order += other.out_of_order;
        self.gaps += other.gaps;
        self.clock_jumps += other.clock_jumps;
        self.saturated += other.saturated;
        self.ahrs += other.ahrs;
    }
}

/// A clipped accelerometer repeats its rail value: an axis above 1.5 g that reads exactly what it
/// read one sample before (phones deliver float32 readings that never repeat exactly while
/// moving). The Nexus 5 and iPhone 4S of the shared bags clip at 2 g when running.
pub fn saturated(previous: &Vector3<f64>, accel: &Vector3<f64>) -> bool {
    previous
        .iter()
        .zip(accel.iter())
        .any(|(a, b)| a == b && b.abs() > 1.5 * GRAVITY)
}

pub struct Pipeline {
    resampler: Resampler,
    windower: Windower,
    source: Box<dyn VelocitySource>,
    integrator: Integrator,
    counters: Counters,
    orienter: Orienter,
    last_accel: Option<Vector3<f64>>,
    grid: Vec<AlignedSample>,
    window: usize,
    stride: usize,
    batch: usize,
    /// Samples of the windows waiting for the source, `window` each.
    pending: Vec<AlignedSample>,
    /// The first waiting window's [`Window::index`].
    pending_index: usize,
    velocities: Vec<Vector2<f64>>,
    recent: Recent,
}

/// The last windows' spans and velocities, for a source whose estimate averages several.
struct Recent {
    span: usize,
    /// Oldest first.
    windows: VecDeque<RecentWindow>,
}

#[derive(Debug, Clone, Copy)]
struct RecentWindow {
    first_ns: i64,
    centre_ns: i64,
    velocity: Vector2<f64>,
}

/// What the last windows span together: from the oldest's first sample, centred on the mean of
/// their centres, at their mean velocity, and how far their velocities lie apart.
#[derive(Debug, Clone, Copy)]
struct Span {
    first_ns: i64,
    centre_ns: i64,
    velocity: Vector2<f64>,
    spread: f64,
}

impl Recent {
    /// Adds a window; returns the span of the last `span` windows.
    fn push(&mut self, window: &Window<'_>, velocity: Vector2<f64>) -> Span {
        let newest = window.centre_ns();
        self.windows.push_back(RecentWindow {
            first_ns: window.first_ns(),
            centre_ns: newest,
            velocity,
        });
        if self.windows.len() > self.span {
            self.windows.pop_front();
        }
        let k = self.windows.len() as i64;
        // Offsets from the newest centre, so that summing stamps cannot overflow.
        let behind: i64 = self.windows.iter().map(|w| newest - w.centre_ns).sum();
        let mean = self
            .windows
            .iter()
            .map(|w| w.velocity)
            .sum::<Vector2<f64>>()
            / k as f64;
        let squares: f64 = self
            .windows
            .iter()
            .map(|w| (w.velocity - mean).norm_squared())
            .sum();
        Span {
            first_ns: self.windows[0].first_ns,
            centre_ns: newest - behind / k,
            velocity: mean,
            // The sample deviation per axis.
            spread: if k > 1 {
                (squares / (2 * (k - 1)) as f64).sqrt()
            } else {
                0.0
            },
        }
    }
}

/// `samples` cut into windows of `size`, the first of them window `first` of its stream.
fn windows(
    samples: &[AlignedSample],
    size: usize,
    first: usize,
) -> impl Iterator<Item = Window<'_>> {
    samples
        .chunks(size)
        .enumerate()
        .map(move |(i, samples)| Window {
            samples,
            index: first + i,
        })
}

impl Pipeline {
    pub fn new(config: &PipelineConfig, source: Box<dyn VelocitySource>) -> Self {
        Pipeline {
            resampler: Resampler::new(config.rate_hz, config.max_gap),
            windower: Windower::new(config.window, config.stride),
            integrator: Integrator::default(),
            counters: Counters::default(),
            orienter: Orienter::new(config.orientation_source, config.max_gap, &config.ahrs),
            last_accel: None,
            grid: Vec::new(),
            window: config.window,
            stride: config.stride.max(1),
            batch: config.batch.max(1),
            pending: Vec::new(),
            pending_index: 0,
            velocities: Vec::new(),
            recent: Recent {
                span: source.span().max(1),
                windows: VecDeque::new(),
            },
            source,
        }
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Feeds one IMU sample; appends the estimates it completes to `out`.
    pub fn push(&mut self, sample: &ImuSample, out: &mut Vec<Estimate>) -> Outcome {
        self.take(sample, out, self.batch)
    }

    /// Feeds one IMU sample and leaves the windows it completes waiting, for [`finish`] or for
    /// [`finish_pooled`] with other streams' (a crowd node's batch). A restart still finishes
    /// the windows before it first, on this pipeline's own source.
    ///
    /// [`finish`]: Pipeline::finish
    /// [`finish_pooled`]: Pipeline::finish_pooled
    pub fn gather(&mut self, sample: &ImuSample, out: &mut Vec<Estimate>) -> Outcome {
        self.take(sample, out, usize::MAX)
    }

    /// Windows waiting for their velocities.
    pub fn waiting(&self) -> usize {
        self.pending.len() / self.window.max(1)
    }

    /// Runs the source once a batch of `batch` windows waits.
    fn take(&mut self, sample: &ImuSample, out: &mut Vec<Estimate>, batch: usize) -> Outcome {
        self.grid.clear();
        let outcome = self.accept(sample);
        self.counters.count(outcome);
        if outcome.restarts() {
            // Windows from before the hole are finished first, then the stream restarts.
            self.finish(out);
            self.windower.reset();
            self.source.reset();
            self.recent.windows.clear();
            self.integrator.hold();
        }
        for s in std::mem::take(&mut self.grid) {
            if let Some(window) = self.windower.push(s) {
                if self.pending.is_empty() {
                    self.pending_index = window.index;
                }
                self.pending.extend_from_slice(window.samples);
            }
            if self.waiting() >= batch {
                self.finish(out);
            }
        }
        outcome
    }

    /// Runs the source on the windows still waiting (end of stream, or before a restart).
    pub fn finish(&mut self, out: &mut Vec<Estimate>) {
        if self.pending.is_empty() {
            return;
        }
        let windows: Vec<Window<'_>> =
            windows(&self.pending, self.window, self.pending_index).collect();
        self.velocities.clear();
        self.source.velocities(&windows, &mut self.velocities);
        let velocities = std::mem::take(&mut self.velocities);
        self.complete(&velocities, out);
        self.velocities = velocities;
    }

    /// Runs the windows waiting in every pipeline of `crowd` through `shared` in one call,
    /// appending each pipeline's estimates to its own list. `shared` is a
    /// [`VelocitySource::share`] of theirs, so each stream gets what its own [`finish`] gives,
    /// to float rounding.
    ///
    /// [`finish`]: Pipeline::finish
    pub fn finish_pooled(
        shared: &mut dyn VelocitySource,
        crowd: &mut [(&mut Pipeline, &mut Vec<Estimate>)],
    ) {
        let mut velocities = Vec::new();
        {
            let windows: Vec<Window<'_>> = crowd
                .iter()
                .flat_map(|(p, _)| windows(&p.pending, p.window, p.pending_index))
                .collect();
            if windows.is_empty() {
                return;
            }
            shared.velocities(&windows, &mut velocities);
        }
        let mut rest = &velocities[..];
        for (pipeline, out) in crowd.iter_mut() {
            let (own, after) = rest.split_at(pipeline.waiting());
            pipeline.complete(own, out);
            rest = after;
        }
    }

    /// Integrates the waiting windows' `velocities` into estimates.
    fn complete(&mut self, velocities: &[Vector2<f64>], out: &mut Vec<Estimate>) {
        for (window, &velocity) in
            windows(&self.pending, self.window, self.pending_index).zip(velocities)
        {
            let span = self.recent.push(&window, velocity);
            let stamp_ns = span.centre_ns;
            let position = self.integrator.step(stamp_ns, span.velocity);
            // The newest window's sample at the stamp (its first, for spans over a window long).
            let at = window
                .samples
                .partition_point(|s| s.stamp_ns < stamp_ns)
                .min(window.samples.len() - 1);
            let from = at.saturating_sub(self.stride / 2);
            let around = &window.samples[from..(from + self.stride).min(window.samples.len())];
            let gyro: Vector3<f64> = around
                .iter()
                .map(|s| s.orientation.inverse() * s.gyro)
                .sum::<Vector3<f64>>()
                / around.len() as f64;
            out.push(Estimate {
                stamp_ns,
                span_first_ns: span.first_ns,
                span_last_ns: window.last_ns(),
                velocity: span.velocity,
                position,
                orientation: window.samples[at].orientation,
                distance: self.integrator.distance(),
                travel: self.integrator.travel(),
                angular_velocity: gyro,
                spread: span.spread,
            });
        }
        self.pending.clear();
    }

    fn accept(&mut self, sample: &ImuSample) -> Outcome {
        if !sample.is_finite() {
            return Outcome::DroppedNonFinite;
        }
        let Some(oriented) = self.orienter.orient(sample) else {
            return Outcome::DroppedNoOrientation;
        };
        let aligned = AlignedSample::new(
            sample.stamp_ns,
            sample.gyro,
            sample.accel,
            oriented.orientation,
        );
        let outcome = match self.resampler.push(aligned, &mut self.grid) {
            Err(_) => return Outcome::DroppedOutOfOrder,
            Ok(Continuity::Continuous) => Outcome::Accepted,
            Ok(Continuity::Gap { seconds }) => Outcome::AcceptedAfterGap(seconds),
            Ok(Continuity::ClockJump { seconds }) => Outcome::AcceptedAfterClockJump(seconds),
        };
        if oriented.by_ahrs {
            self.counters.ahrs += 1;
        }
        if self
            .last_accel
            .is_some_and(|last| saturated(&last, &sample.accel))
        {
            self.counters.saturated += 1;
        }
        self.last_accel = Some(sample.accel);
        outcome
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    struct Constant(Vector2<f64>);

    impl VelocitySource for Constant {
        fn velocity(&mut self, _window: &Window<'_>) -> Vector2<f64> {
            self.0
        }
    }

    fn sample(stamp_ns: i64) -> ImuSample {
        ImuSample {
            stamp_ns,
            gyro: Vector3::zeros(),
            accel: Vector3::new(0.0, 0.0, 9.81),
            orientation: Some(UnitQuaternion::identity()),
        }
    }

    fn pipeline() -> Pipeline {
        pipeline_with(OrientationSource::Auto)
    }

    fn pipeline_with(orientation_source: OrientationSource) -> Pipeline {
        let config = PipelineConfig {
            orientation_source,
            ..PipelineConfig::default()
        };
        Pipeline::new(&config, Box::new(Constant(Vector2::new(1.0, 0.0))))
    }

    #[test]
    fn outputs_come_every_stride_stamped_at_window_centres() {
        let mut p = pipeline();
        let mut out = Vec::new();
        for i in 0..400 {
            assert_eq!(p.push(&sample(i * 5_000_000), &mut out), Outcome::Accepted);
        }
        // Windows end at samples 199, 209, ..., 399: 21 outputs, 50 ms apart.
        assert_eq!(out.len(), 21);
        assert_eq!(out[0].stamp_ns, 199 * 5_000_000 / 2);
        assert!(
            out.windows(2)
                .all(|w| w[1].stamp_ns - w[0].stamp_ns == 50_000_000)
        );
        assert_eq!(out[0].position, Vector2::zeros());
        assert!(
            (out[20].position.x - 1.0).abs() < 1e-12,
            "20 x 50 ms at 1 m/s"
        );
    }

    #[test]
    fn estimates_carry_the_body_rate_and_the_motion_integrated() {
        // A phone on its side turning about its own z axis at 0.5 rad/s.
        let side = UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0);
        let mut p = pipeline();
        let mut out = Vec::new();
        for i in 0..400 {
            let s = ImuSample {
                gyro: Vector3::new(0.0, 0.0, 0.5),
                accel: side.inverse() * Vector3::new(0.0, 0.0, 9.81),
                orientation: Some(side),
                ..sample(i * 5_000_000)
            };
            p.push(&s, &mut out);
        }
        let last = out.last().unwrap();
        assert!((last.angular_velocity - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-9);
        // 20 steps of 50 ms at 1 m/s.
        assert!(
            (last.travel.seconds - 1.0).abs() < 1e-9,
            "{:?}",
            last.travel
        );
        assert!(
            (last.travel.speed_sq - 1.0).abs() < 1e-9,
            "{:?}",
            last.travel
        );
    }

    /// Batching changes when outputs appear, not what they are, for a source spanning several
    /// windows too.
    #[test]
    fn batched_windows_give_the_same_outputs() {
        let run = |batch: usize, spanning: bool| {
            let config = PipelineConfig {
                batch,
                ..PipelineConfig::default()
            };
            let source: Box<dyn VelocitySource> = if spanning {
                Box::new(Counting(0.0))
            } else {
                Box::new(Constant(Vector2::new(0.5, 1.0)))
            };
            let mut p = Pipeline::new(&config, source);
            let mut out = Vec::new();
            for i in 0..1000 {
                p.push(&sample(i * 5_000_000), &mut out);
            }
            let before_finish = out.len();
            p.finish(&mut out);
            (before_finish, out)
        };
        for spanning in [false, true] {
            let (_, single) = run(1, spanning);
            let (early, batched) = run(16, spanning);
            assert_eq!(single, batched);
            assert!(
                early < batched.len(),
                "the last partial batch waits for finish"
            );
            assert_eq!(single.len(), 81);
        }
    }

    /// A source that keeps no state: the window's index and its first sample's x acceleration.
    struct Indexed;

    impl VelocitySource for Indexed {
        fn velocity(&mut self, window: &Window<'_>) -> Vector2<f64> {
            Vector2::new(window.index as f64, window.samples[0].accel.x)
        }

        fn span(&self) -> usize {
            4
        }

        fn share(&self) -> Option<Box<dyn VelocitySource>> {
            Some(Box::new(Indexed))
        }
    }

    /// Streams whose windows run pooled through one shared source, at whatever moments they
    /// come due together, get exactly what each stream's own pipeline gives: holes included.
    #[test]
    fn pooled_streams_get_what_each_pipeline_gives_alone() {
        let stream = |k: usize| -> Vec<ImuSample> {
            let mut t = k as i64 * 1_700_000;
            (0..900)
                .map(|i| {
                    // Stream 1 has a 0.5 s hole at sample 400.
                    t += if k == 1 && i == 400 {
                        500_000_000
                    } else {
                        5_000_000
                    };
                    let mut s = sample(t);
                    s.accel.x = (k * 1000 + i) as f64;
                    s
                })
                .collect()
        };
        let streams: Vec<Vec<ImuSample>> = (0..3).map(stream).collect();
        let alone: Vec<Vec<Estimate>> = streams
            .iter()
            .map(|samples| {
                let mut p = Pipeline::new(&PipelineConfig::default(), Box::new(Indexed));
                let mut out = Vec::new();
                samples.iter().for_each(|s| {
                    p.push(s, &mut out);
                });
                out
            })
            .collect();
        let mut pipelines: Vec<Pipeline> = (0..3)
            .map(|_| Pipeline::new(&PipelineConfig::default(), Box::new(Indexed)))
            .collect();
        let mut outs = vec![Vec::new(); 3];
        let mut shared = Indexed;
        for i in 0..900 {
            for ((p, out), samples) in pipelines.iter_mut().zip(outs.iter_mut()).zip(&streams) {
                p.gather(&samples[i], out);
            }
            // Batches of uneven sizes: every 7th sample, and the streams' windows interleaved.
            if i % 7 == 0 {
                let mut crowd: Vec<(&mut Pipeline, &mut Vec<Estimate>)> =
                    pipelines.iter_mut().zip(outs.iter_mut()).collect();
                Pipeline::finish_pooled(&mut shared, &mut crowd);
                assert!(crowd.iter().all(|(p, _)| p.waiting() == 0));
            }
        }
        for (p, out) in pipelines.iter_mut().zip(outs.iter_mut()) {
            p.finish(out);
        }
        assert_eq!(outs, alone);
        assert!(
            alone[1]
                .iter()
                .any(|e| e.velocity.x == 0.0 && e.span_first_ns > 2_000_000_000)
        );
        assert_eq!(alone[0].len(), 71);
    }

    /// Velocity k on the k-th window since a restart, averaged over spans of 4 windows.
    struct Counting(f64);

    impl VelocitySource for Counting {
        fn velocity(&mut self, _window: &Window<'_>) -> Vector2<f64> {
            self.0 += 1.0;
            Vector2::new(self.0, 0.0)
        }

        fn span(&self) -> usize {
            4
        }

        fn reset(&mut self) {
            self.0 = 0.0;
        }
    }

    /// A source whose estimate averages the last few windows (the cycled yaw ensemble) gets
    /// their mean velocity, stamped at the centre of their joint span, from the first window
    /// after each restart on.
    #[test]
    fn a_source_spanning_several_windows_is_averaged_over_them_and_stamped_at_their_centre() {
        let mut p = Pipeline::new(&PipelineConfig::default(), Box::new(Counting(0.0)));
        let mut out = Vec::new();
        let ms = |i: i64| i * 5_000_000;
        for i in 0..300 {
            p.push(&sample(ms(i)), &mut out);
        }
        let x: Vec<f64> = out.iter().map(|e| e.velocity.x).collect();
        assert_eq!(&x[..6], &[1.0, 1.5, 2.0, 2.5, 3.5, 4.5]);
        // Their sample deviation per axis: windows 3 to 6 lie 1.5, 0.5, 0.5, 1.5 from 4.5.
        assert_eq!(out[0].spread, 0.0);
        assert!((out[1].spread - 0.5).abs() < 1e-12);
        assert!((out[5].spread - (5.0f64 / 6.0).sqrt()).abs() < 1e-12);
        // Windows k = 0, 1, ... span samples 10k to 10k + 199, centred at 10k + 99.5 samples.
        let firsts: Vec<i64> = out.iter().map(|e| e.span_first_ns).collect();
        assert_eq!(&firsts[..6], &[0, 0, 0, 0, ms(10), ms(20)]);
        assert_eq!(out[5].span_last_ns, ms(249));
        assert_eq!(out[0].stamp_ns, ms(199) / 2);
        assert_eq!(out[5].stamp_ns, (ms(20) + ms(249)) / 2);
        // Position integrates the averaged velocities between the stamps.
        let (a, b) = (out[4], out[5]);
        let dt = (b.stamp_ns - a.stamp_ns) as f64 * 1e-9;
        assert!((b.position.x - a.position.x - 4.5 * dt).abs() < 1e-12);
        // A hole restarts the span: the first estimate after it is one window's again.
        let before = out.len();
        for i in 400..700 {
            p.push(&sample(ms(i)), &mut out);
        }
        assert_eq!(out[before].velocity.x, 1.0);
        assert_eq!(out[before].spread, 0.0);
        assert_eq!(out[before].span_first_ns, ms(400));
    }

    #[test]
    fn bad_samples_are_dropped_and_counted() {
        let mut p = pipeline_with(OrientationSource::Message);
        let mut out = Vec::new();
        p.push(&sample(0), &mut out);
        let mut nan = sample(5_000_000);
        nan.gyro.x = f64::NAN;
        assert_eq!(p.push(&nan, &mut out), Outcome::DroppedNonFinite);
        let mut blind = sample(5_000_000);
        blind.orientation = None;
        assert_eq!(p.push(&blind, &mut out), Outcome::DroppedNoOrientation);
        assert_eq!(p.push(&sample(0), &mut out), Outcome::DroppedOutOfOrder);
        assert_eq!(p.push(&sample(5_000_000), &mut out), Outcome::Accepted);
        let c = p.counters();
        assert_eq!(
            (c.accepted, c.non_finite, c.no_orientation, c.out_of_order),
            (2, 1, 1, 1)
        );
        assert_eq!(c.dropped(), 3);
    }

    #[test]
    fn a_clock_jump_back_restarts_the_stream_instead_of_dropping_everything_after_it() {
        let mut p = pipeline();
        let mut out = Vec::new();
        for i in 0..400 {
            p.push(&sample(100_000_000_000 + i * 5_000_000), &mut out);
        }
        let before = out.len();
        let last = out.last().unwrap().position;
        // The clock goes back 100 s; a small step back is still an out-of-order sample.
        let Outcome::AcceptedAfterClockJump(back) = p.push(&sample(0), &mut out) else {
            panic!("not taken as a clock jump");
        };
        assert!((back - 101.995).abs() < 1e-9, "{back}");
        assert_eq!(
            p.push(&sample(-5_000_000), &mut out),
            Outcome::DroppedOutOfOrder
        );
        for i in 1..400 {
            assert_eq!(p.push(&sample(i * 5_000_000), &mut out), Outcome::Accepted);
        }
        assert!(out.len() > before + 15, "outputs resume after the jump");
        // Position holds across the jump, then integrates again at 1 m/s.
        assert_eq!(out[before].position, last);
        assert!(out.last().unwrap().position.x > last.x + 0.5);
        assert_eq!(p.counters().clock_jumps, 1);
    }

    #[test]
    fn a_clipped_accelerometer_is_counted() {
        let mut p = pipeline();
        let mut out = Vec::new();
        for i in 0..10 {
            let mut s = sample(i * 5_000_000);
            s.accel.x = if i < 5 { 1.0 + i as f64 } else { 19.6133 };
            p.push(&s, &mut out);
        }
        assert_eq!(p.counters().saturated, 4);
    }

    #[test]
    fn rate_changes_mid_stream_keep_the_output_grid() {
        let mut p = pipeline();
        let mut out = Vec::new();
        let mut t = 0i64;
        for (rate, seconds) in [(100, 5), (200, 5), (50, 5)] {
            for _ in 0..rate * seconds {
                assert_eq!(p.push(&sample(t), &mut out), Outcome::Accepted);
                t += 1_000_000_000 / rate;
            }
        }
        // One output every 50 ms from the first full window on, whatever the input rate.
        let steps: Vec<i64> = out
            .windows(2)
            .map(|w| w[1].stamp_ns - w[0].stamp_ns)
            .collect();
        assert!(steps.iter().all(|&d| d == 50_000_000), "{steps:?}");
        // The grid spans 0 to 14.98 s: 2997 points, (2997 - 200) / 10 + 1 windows.
        assert_eq!(out.len(), 280);
        let c = p.counters();
        assert_eq!((c.gaps, c.dropped()), (0, 0));
    }

    #[test]
    fn samples_oriented_by_the_ahrs_are_counted() {
        let mut p = pipeline();
        let mut out = Vec::new();
        // 4 s with orientation: the first 3 s (600 samples) while the message's settles.
        for i in 0..800 {
            assert_eq!(p.push(&sample(i * 5_000_000), &mut out), Outcome::Accepted);
        }
        let mut blind = sample(800 * 5_000_000);
        blind.orientation = None;
        assert_eq!(p.push(&blind, &mut out), Outcome::Accepted);
        // From now on even messages with an orientation are oriented by the AHRS (one frame).
        assert_eq!(
            p.push(&sample(801 * 5_000_000), &mut out),
            Outcome::Accepted
        );
        let c = p.counters();
        assert_eq!((c.accepted, c.ahrs, c.dropped()), (802, 602, 0));
    }

    #[test]
    fn a_gap_restarts_the_window_and_holds_position() {
        let mut p = pipeline();
        let mut out = Vec::new();
        for i in 0..300 {
            p.push(&sample(i * 5_000_000), &mut out);
        }
        let before = *out.last().unwrap();
        out.clear();
        let resume = 300 * 5_000_000 + 2_000_000_000;
        let Outcome::AcceptedAfterGap(gap) = p.push(&sample(resume), &mut out) else {
            panic!("the hole is not reported");
        };
        assert!((gap - 2.005).abs() < 1e-9);
        for i in 1..220 {
            p.push(&sample(resume + i * 5_000_000), &mut out);
        }
        // A full new window is needed; its first output keeps the position from before the gap.
        assert_eq!(out[0].stamp_ns, resume + 199 * 5_000_000 / 2);
        assert_eq!(out[0].position, before.position);
        assert_eq!(p.counters().gaps, 1);
    }
}
