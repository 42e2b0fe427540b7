//! Controlled perturbations of an IMU stream, for `eval --perturb`: what another phone, hold or
//! driver changes in the samples, applied before the pipeline, so that the scores show what each
//! method is robust to. Each is deterministic (its noise is seeded), so a run repeats exactly.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

use nalgebra::{UnitQuaternion, Vector3};

use crate::imu::ImuSample;
use crate::resample::period_ns;
use crate::rng::Rng;

/// Half the span of the moving mean that [`Perturbation::Bounce`] keeps, ns: the walk's mean
/// acceleration over 2 s, centred, is its slow part; the rest is the bounce of each step.
const BOUNCE_HALF_SPAN_NS: i64 = 1_000_000_000;

/// The slow part of a walk's world-frame acceleration that [`Perturbation::Bounce`] keeps: at
/// each sample, the mean of the samples within [`BOUNCE_HALF_SPAN_NS`] either side. Training's
/// bounce augmentation scales around it, so that what it teaches is what `eval` checks.
/// `stamps` must be sorted.
pub fn slow_acceleration(stamps: &[i64], world: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let (mut lo, mut hi, mut sum) = (0, 0, Vector3::zeros());
    stamps
        .iter()
        .map(|&t| {
            while hi < stamps.len() && stamps[hi] - t <= BOUNCE_HALF_SPAN_NS {
                sum += world[hi];
                hi += 1;
            }
            while t - stamps[lo] > BOUNCE_HALF_SPAN_NS {
                sum -= world[lo];
                lo += 1;
            }
            sum / (hi - lo) as f64
        })
        .collect()
}

/// One perturbation and its size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Perturbation {
    /// The dynamic part of the world-frame acceleration (the acceleration less its 2 s centred
    /// moving mean, in the frame of the sample's orientation) scaled by this factor: a phone
    /// held more gently (< 1) or more loosely (> 1) at the same walk. Gravity, gyro and
    /// orientation stay as they are; samples without an orientation pass unchanged.
    Bounce(f64),
    /// The accelerometer's gain, a factor on every axis.
    AccelGain(f64),
    /// An accelerometer bias added to every body axis, m/s^2.
    AccelBias(f64),
    /// A gyro bias added to every body axis, deg/s.
    GyroBias(f64),
    /// White Gaussian noise on every accelerometer axis, standard deviation in m/s^2.
    AccelNoise(f64),
    /// White Gaussian noise on every gyro axis, standard deviation in deg/s.
    GyroNoise(f64),
    /// A low-pass filter on accelerometer and gyro, as some phones apply: two first-order
    /// stages at this cut-off, Hz.
    LowPass(f64),
    /// The input decimated to at most this rate, Hz (a slower phone; a rate above the input's
    /// leaves it as it is).
    Rate(f64),
    /// Each stamp moved by up to this much either way, uniformly, ms (kept in order).
    Jitter(f64),
    /// The orientation tilted by this angle about the world's x axis, deg: a gravity estimate
    /// that is off by that much.
    Tilt(f64),
}

impl Perturbation {
    fn name(&self) -> &'static str {
        match self {
            Perturbation::Bounce(_) => "bounce",
            Perturbation::AccelGain(_) => "accel-gain",
            Perturbation::AccelBias(_) => "accel-bias",
            Perturbation::GyroBias(_) => "gyro-bias",
            Perturbation::AccelNoise(_) => "accel-noise",
            Perturbation::GyroNoise(_) => "gyro-noise",
            Perturbation::LowPass(_) => "lowpass",
            Perturbation::Rate(_) => "rate",
            Perturbation::Jitter(_) => "jitter",
            Perturbation::Tilt(_) => "tilt",
        }
    }

    fn value(&self) -> f64 {
        match *self {
            Perturbation::Bounce(v)
            | Perturbation::AccelGain(v)
            | Perturbation::AccelBias(v)
            | Perturbation::GyroBias(v)
            | Perturbation::AccelNoise(v)
            | Perturbation::GyroNoise(v)
            | Perturbation::LowPass(v)
            | Perturbation::Rate(v)
            | Perturbation::Jitter(v)
            | Perturbation::Tilt(v) => v,
        }
    }
}

/// As `--perturb` names it: `NAME=VALUE`, e.g. `bounce=0.5`.
impl fmt::Display for Perturbation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}={}", self.name(), self.value())
    }
}

impl FromStr for Perturbation {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        const NAMES: &str = "bounce, accel-gain, accel-bias, gyro-bias, accel-noise, gyro-noise, \
                             lowpass, rate, jitter or tilt";
        let (name, value) = s
            .trim()
            .split_once('=')
            .ok_or_else(|| format!("{s:?}: a perturbation is NAME=VALUE ({NAMES})"))?;
        let v: f64 = value
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .ok_or_else(|| format!("{s:?}: {value:?} is not a number"))?;
        let (p, valid) = match name {
            "bounce" => (Perturbation::Bounce(v), v >= 0.0),
            "accel-gain" => (Perturbation::AccelGain(v), v > 0.0),
            "accel-bias" => (Perturbation::AccelBias(v), true),
            "gyro-bias" => (Perturbation::GyroBias(v), true),
            "accel-noise" => (Perturbation::AccelNoise(v), v >= 0.0),
            "gyro-noise" => (Perturbation::GyroNoise(v), v >= 0.0),
            "lowpass" => (Perturbation::LowPass(v), v > 0.0),
            "rate" => (Perturbation::Rate(v), v > 0.0),
            "jitter" => (Perturbation::Jitter(v), v >= 0.0),
            "tilt" => (Perturbation::Tilt(v), (0.0..=45.0).contains(&v)),
            _ => return Err(format!("{s:?}: unknown perturbation (use {NAMES})")),
        };
        if !valid {
            return Err(format!("{s:?}: out of range for {name}"));
        }
        Ok(p)
    }
}

/// A perturbation applied to one stream, sample by sample. Samples come out in stamp order,
/// [`Perturbation::Bounce`]'s a second behind (it needs the second after each sample).
#[derive(Debug, Clone)]
pub struct Perturber {
    perturbation: Perturbation,
    rng: Rng,
    /// Bounce: the samples of the last two seconds with their world-frame acceleration.
    recent: VecDeque<(ImuSample, Option<Vector3<f64>>)>,
    /// Bounce: the next sample of `recent` to let out.
    next: usize,
    /// Low-pass: the last stamp and both stages of accelerometer and gyro.
    filtered: Option<(i64, [Vector3<f64>; 4])>,
    /// Rate: the stamp the next sample is due at. Jitter: the last stamp let out.
    mark_ns: Option<i64>,
}

impl Perturber {
    pub fn new(perturbation: Perturbation) -> Self {
        Perturber {
            perturbation,
            rng: Rng::new(0x5045_5254, 0, 0),
            recent: VecDeque::new(),
            next: 0,
            filtered: None,
            mark_ns: None,
        }
    }

    /// Appends to `out` what `sample` lets out.
    pub fn push(&mut self, sample: &ImuSample, out: &mut Vec<ImuSample>) {
        let mut s = *sample;
        match self.perturbation {
            Perturbation::Bounce(k) => return self.bounce(s, k, out),
            Perturbation::AccelGain(g) => s.accel *= g,
            Perturbation::AccelBias(b) => s.accel += Vector3::repeat(b),
            Perturbation::GyroBias(b) => s.gyro += Vector3::repeat(b.to_radians()),
            Perturbation::AccelNoise(std) => s.accel += self.noise(std),
            Perturbation::GyroNoise(std) => s.gyro += self.noise(std.to_radians()),
            Perturbation::LowPass(hz) => self.low_pass(&mut s, hz),
            Perturbation::Rate(hz) => {
                let period = period_ns(hz);
                // A sample a little before its due stamp still counts, so jitter skips none.
                let due = match self.mark_ns {
                    Some(due) if s.stamp_ns < due - period / 8 => return,
                    Some(due) if s.stamp_ns - due < period => due,
                    _ => s.stamp_ns,
                };
                self.mark_ns = Some(due + period);
            }
            Perturbation::Jitter(ms) => {
                let shift = (self.rng.uniform(-ms, ms) * 1e6).round() as i64;
                let stamp = s.stamp_ns + shift;
                s.stamp_ns = self.mark_ns.map_or(stamp, |last| stamp.max(last + 1));
                self.mark_ns = Some(s.stamp_ns);
            }
            Perturbation::Tilt(deg) => {
                let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), deg.to_radians());
                s.orientation = s.orientation.map(|q| tilt * q);
            }
        }
        out.push(s);
    }

    /// The end of the stream: appends the samples still held back.
    pub fn finish(&mut self, out: &mut Vec<ImuSample>) {
        if let Perturbation::Bounce(k) = self.perturbation {
            while self.next < self.recent.len() {
                self.let_out(k, out);
            }
            self.recent.clear();
            self.next = 0;
        }
    }

    fn noise(&mut self, std: f64) -> Vector3<f64> {
        Vector3::new(self.rng.normal(), self.rng.normal(), self.rng.normal()) * std
    }

    fn low_pass(&mut self, s: &mut ImuSample, hz: f64) {
        let (t, mut y) = self
            .filtered
            .unwrap_or((s.stamp_ns, [s.accel, s.accel, s.gyro, s.gyro]));
        // A stamp that does not advance (the pipeline drops it) leaves the filter as it is.
        if s.stamp_ns > t {
            let dt = (s.stamp_ns - t) as f64 * 1e-9;
            let rc = 1.0 / (std::f64::consts::TAU * hz);
            let alpha = dt / (rc + dt);
            for (stage, input) in [(0, s.accel), (2, s.gyro)] {
                y[stage] += alpha * (input - y[stage]);
                y[stage + 1] += alpha * (y[stage] - y[stage + 1]);
            }
        }
        self.filtered = Some((t.max(s.stamp_ns), y));
        s.accel = y[1];
        s.gyro = y[3];
    }

    fn bounce(&mut self, s: ImuSample, k: f64, out: &mut Vec<ImuSample>) {
        // A non-finite sample (the pipeline drops it) must not spoil its neighbours' mean.
        let world = s
            .orientation
            .map(|q| q * s.accel)
            .filter(|w| w.iter().all(|c| c.is_finite()));
        self.recent.push_back((s, world));
        while self.next < self.recent.len()
            && s.stamp_ns - self.recent[self.next].0.stamp_ns >= BOUNCE_HALF_SPAN_NS
        {
            self.let_out(k, out);
        }
    }

    /// Lets out the next held sample, its dynamic acceleration scaled by `k` around the mean of
    /// the samples within a second either side; forgets what no later sample needs.
    fn let_out(&mut self, k: f64, out: &mut Vec<ImuSample>) {
        let (mut s, world) = self.recent[self.next];
        let t = s.stamp_ns;
        if let (Some(a), Some(q)) = (world, s.orientation) {
            let (sum, n) = self
                .recent
                .iter()
                .filter(|(o, _)| (o.stamp_ns - t).abs() <= BOUNCE_HALF_SPAN_NS)
                .filter_map(|(_, w)| *w)
                .fold((Vector3::zeros(), 0usize), |(sum, n), w| (sum + w, n + 1));
            let mean = sum / n as f64;
            s.accel = q.inverse() * (mean + (a - mean) * k);
        }
        out.push(s);
        self.next += 1;
        while self
            .recent
            .front()
            .is_some_and(|(o, _)| t - o.stamp_ns > BOUNCE_HALF_SPAN_NS)
        {
            self.recent.pop_front();
            self.next -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 10 s at 200 Hz of a phone turned 30 degrees about the vertical, bouncing 2 m/s^2 at 2 Hz
    /// on a walk that slowly speeds up (a 0.1 m/s^2 push along world x).
    fn walk() -> Vec<ImuSample> {
        let q = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5);
        (0..2000)
            .map(|i| {
                let t = i as f64 / 200.0;
                let world = Vector3::new(
                    0.1,
                    0.0,
                    9.81 + 2.0 * (std::f64::consts::TAU * 2.0 * t).sin(),
                );
                ImuSample {
                    stamp_ns: i * 5_000_000,
                    gyro: Vector3::new(0.01, -0.02, 0.3),
                    accel: q.inverse() * world,
                    orientation: Some(q),
                }
            })
            .collect()
    }

    fn run(p: &str, samples: &[ImuSample]) -> Vec<ImuSample> {
        let mut perturber = Perturber::new(p.parse().unwrap());
        let mut out = Vec::new();
        for s in samples {
            perturber.push(s, &mut out);
        }
        perturber.finish(&mut out);
        out
    }

    fn world(s: &ImuSample) -> Vector3<f64> {
        s.orientation.unwrap() * s.accel
    }

    #[test]
    fn names_round_trip_and_bad_ones_are_clear_errors() {
        for s in [
            "bounce=0.5",
            "accel-gain=1.1",
            "gyro-bias=-2",
            "lowpass=5",
            "tilt=3",
        ] {
            assert_eq!(s.parse::<Perturbation>().unwrap().to_string(), s);
        }
        for bad in [
            "bounce",
            "bounce=x",
            "wobble=1",
            "tilt=60",
            "rate=0",
            "bounce=NaN",
        ] {
            let e = bad.parse::<Perturbation>().unwrap_err();
            assert!(e.contains(bad), "{e}");
        }
    }

    /// Away from the ends, the bounce is scaled and the walk's slow part, gravity, gyro and
    /// orientation stay; every sample comes out once, in order.
    #[test]
    fn bounce_scales_the_dynamic_acceleration_only() {
        let clean = walk();
        let out = run("bounce=0.3", &clean);
        assert_eq!(out.len(), clean.len());
        for (a, b) in clean.iter().zip(&out).skip(400).take(1200) {
            assert_eq!(
                (a.stamp_ns, a.gyro, a.orientation),
                (b.stamp_ns, b.gyro, b.orientation)
            );
            let (wa, wb) = (world(a), world(b));
            // A whole number of bounce cycles in the 2 s mean: it is the slow part exactly.
            let slow = Vector3::new(0.1, 0.0, 9.81);
            assert!(((wb - slow) - (wa - slow) * 0.3).norm() < 1e-2, "{wa} {wb}");
        }
        let same = run("bounce=1", &clean);
        for (a, b) in clean.iter().zip(&same) {
            assert!((a.accel - b.accel).norm() < 1e-9);
        }
    }

    /// Training's slow part is the one the perturbation scales around: a window's bounce
    /// scaled by hand around it is what the perturber makes of the whole stream.
    #[test]
    fn slow_acceleration_is_what_bounce_keeps() {
        let clean = walk();
        let stamps: Vec<i64> = clean.iter().map(|s| s.stamp_ns).collect();
        let worlds: Vec<Vector3<f64>> = clean.iter().map(world).collect();
        let slow = slow_acceleration(&stamps, &worlds);
        let out = run("bounce=0.4", &clean);
        for i in 0..clean.len() {
            let by_hand = slow[i] + (worlds[i] - slow[i]) * 0.4;
            assert!((by_hand - world(&out[i])).norm() < 1e-9, "sample {i}");
        }
    }

    #[test]
    fn biases_gain_and_tilt_are_what_they_say() {
        let clean = walk();
        let s = &clean[100];
        let one = |p: &str| run(p, &clean[100..101])[0];
        assert_eq!(one("accel-gain=1.1").accel, s.accel * 1.1);
        assert_eq!(one("accel-bias=0.2").accel, s.accel + Vector3::repeat(0.2));
        assert!(
            (one("gyro-bias=1").gyro - s.gyro - Vector3::repeat(1f64.to_radians())).norm() < 1e-12
        );
        let tilted = one("tilt=3");
        let angle = tilted
            .orientation
            .unwrap()
            .angle_to(&s.orientation.unwrap());
        assert!((angle - 3f64.to_radians()).abs() < 1e-9, "{angle}");
    }

    /// Noise of the asked spread, the same on every run.
    #[test]
    fn noise_has_its_spread_and_repeats() {
        let clean = walk();
        let out = run("accel-noise=0.5", &clean);
        let var = clean
            .iter()
            .zip(&out)
            .map(|(a, b)| (b.accel - a.accel).norm_squared())
            .sum::<f64>()
            / (3.0 * clean.len() as f64);
        assert!((var.sqrt() - 0.5).abs() < 0.03, "{}", var.sqrt());
        assert_eq!(out, run("accel-noise=0.5", &clean));
    }

    #[test]
    fn rate_and_jitter_keep_the_stamps_in_order() {
        let clean = walk();
        let slow = run("rate=50", &clean);
        assert_eq!(slow.len(), 500);
        assert!(
            slow.windows(2)
                .all(|w| w[1].stamp_ns - w[0].stamp_ns == 20_000_000)
        );
        assert_eq!(run("rate=400", &clean).len(), clean.len());
        let jittered = run("jitter=4", &clean);
        assert_eq!(jittered.len(), clean.len());
        assert!(jittered.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns));
        let moved = clean
            .iter()
            .zip(&jittered)
            .map(|(a, b)| (b.stamp_ns - a.stamp_ns).abs());
        assert!(moved.clone().all(|d| d <= 4_000_000) && moved.max() > Some(3_000_000));
    }

    /// A 5 Hz low-pass leaves the slow walk and takes most of a 40 Hz vibration away.
    #[test]
    fn low_pass_keeps_the_walk_and_damps_vibration() {
        let mut clean = walk();
        for (i, s) in clean.iter_mut().enumerate() {
            s.accel.x += (std::f64::consts::TAU * 40.0 * i as f64 / 200.0).sin();
        }
        let out = run("lowpass=5", &clean);
        let vibration = |v: &[ImuSample]| {
            v.windows(2)
                .skip(200)
                .map(|w| (w[1].accel.x - w[0].accel.x).abs())
                .sum::<f64>()
        };
        assert!(vibration(&out) < 0.2 * vibration(&clean));
        let mean = |v: &[ImuSample]| v[200..].iter().map(|s| s.accel.z).sum::<f64>() / 1800.0;
        assert!((mean(&out) - mean(&clean)).abs() < 0.05);
    }
}
