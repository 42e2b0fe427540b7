//! Resampling onto the model's uniform grid and cutting the stream into overlapping windows.
//!
//! Phones deliver 95-200 Hz with jittery stamps; the networks expect exactly `rate` Hz. Each grid
//! point interpolates the two aligned samples around it (linear for vectors, slerp for the
//! orientation), from header stamps only.

use std::collections::VecDeque;

use nalgebra::UnitQuaternion;

use crate::align::AlignedSample;

/// What a pushed sample did to the stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Continuity {
    Continuous,
    /// The sample came after a hole longer than the allowed gap: the grid restarted at it.
    Gap {
        seconds: f64,
    },
    /// The stamps went back by more than the allowed gap (a clock reset, a replay loop): the
    /// grid restarted at the sample.
    ClockJump {
        seconds: f64,
    },
}

/// A sample whose stamp is not after the previous one; it is dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NotAfterPrevious {
    pub stamp_ns: i64,
    pub previous_ns: i64,
}

/// The grid spacing of `rate_hz`, whole nanoseconds: what every window and target is cut on.
pub fn period_ns(rate_hz: f64) -> i64 {
    (1e9 / rate_hz).round() as i64
}

#[derive(Debug, Clone)]
pub struct Resampler {
    period_ns: i64,
    max_gap_ns: i64,
    prev: Option<AlignedSample>,
    next_ns: i64,
}

impl Resampler {
    pub fn new(rate_hz: f64, max_gap_s: f64) -> Self {
        Resampler {
            period_ns: period_ns(rate_hz),
            max_gap_ns: (max_gap_s * 1e9).round() as i64,
            prev: None,
            next_ns: 0,
        }
    }

    pub fn period_ns(&self) -> i64 {
        self.period_ns
    }

    /// Forgets the stream; the next sample starts a new grid.
    pub fn reset(&mut self) {
        self.prev = None;
    }

    /// Feeds one aligned sample; appends every grid point it completes to `out`.
    pub fn push(
        &mut self,
        s: AlignedSample,
        out: &mut Vec<AlignedSample>,
    ) -> Result<Continuity, NotAfterPrevious> {
        let Some(a) = self.prev else {
            self.restart(s, out);
            return Ok(Continuity::Continuous);
        };
        if s.stamp_ns < a.stamp_ns - self.max_gap_ns {
            self.restart(s, out);
            return Ok(Continuity::ClockJump {
                seconds: (a.stamp_ns - s.stamp_ns) as f64 * 1e-9,
            });
        }
        if s.stamp_ns <= a.stamp_ns {
            return Err(NotAfterPrevious {
                stamp_ns: s.stamp_ns,
                previous_ns: a.stamp_ns,
            });
        }
        let span = s.stamp_ns - a.stamp_ns;
        if span > self.max_gap_ns {
            self.restart(s, out);
            return Ok(Continuity::Gap {
                seconds: span as f64 * 1e-9,
            });
        }
        while self.next_ns <= s.stamp_ns {
            let f = (self.next_ns - a.stamp_ns) as f64 / span as f64;
            out.push(AlignedSample {
                stamp_ns: self.next_ns,
                gyro: a.gyro.lerp(&s.gyro, f),
                accel: a.accel.lerp(&s.accel, f),
                // Renormalised: between close orientations slerp's weights come from acos and
                // sqrt of a dot product near 1, which leaves its result off unit by up to 1e-9.
                orientation: a
                    .orientation
                    .try_slerp(&s.orientation, f, 1e-12)
                    .map_or(s.orientation, |q| {
                        UnitQuaternion::new_normalize(q.into_inner())
                    }),
            });
            self.next_ns += self.period_ns;
        }
        self.prev = Some(s);
        Ok(Continuity::Continuous)
    }

    fn restart(&mut self, s: AlignedSample, out: &mut Vec<AlignedSample>) {
        out.push(s);
        self.next_ns = s.stamp_ns + self.period_ns;
        self.prev = Some(s);
    }
}

/// `size` consecutive grid samples, the unit a velocity source turns into one velocity.
#[derive(Debug, Clone, Copy)]
pub struct Window<'a> {
    pub samples: &'a [AlignedSample],
    /// Windows before this one since the stream (re)started: what a source that varies by
    /// window (a network's cycled yaw turn) keys on, so it keeps no state of its own and one
    /// call may run the windows of several streams.
    pub index: usize,
}

impl Window<'_> {
    pub fn first_ns(&self) -> i64 {
        self.samples.first().map_or(0, |s| s.stamp_ns)
    }

    pub fn last_ns(&self) -> i64 {
        self.samples.last().map_or(0, |s| s.stamp_ns)
    }

    /// The time the window describes, and so the stamp of the output it produces.
    pub fn centre_ns(&self) -> i64 {
        self.first_ns() + (self.last_ns() - self.first_ns()) / 2
    }
}

/// Sliding window of `size` samples advanced by `stride`.
#[derive(Debug, Clone)]
pub struct Windower {
    size: usize,
    stride: usize,
    buf: VecDeque<AlignedSample>,
    since_emit: usize,
    emitted: bool,
    /// Windows emitted since the last reset.
    windows: usize,
}

impl Windower {
    pub fn new(size: usize, stride: usize) -> Self {
        Windower {
            size,
            stride,
            buf: VecDeque::with_capacity(size + 1),
            since_emit: 0,
            emitted: false,
            windows: 0,
        }
    }

    pub fn reset(&mut self) {
        self.buf.clear();
        self.since_emit = 0;
        self.emitted = false;
        self.windows = 0;
    }

    /// Adds a grid sample; returns the window when one is due.
    pub fn push(&mut self, s: AlignedSample) -> Option<Window<'_>> {
        self.buf.push_back(s);
        if self.buf.len() > self.size {
            self.buf.pop_front();
        }
        self.since_emit += 1;
        if self.buf.len() < self.size || (self.emitted && self.since_emit < self.stride) {
            return None;
        }
        self.emitted = true;
        self.since_emit = 0;
        self.windows += 1;
        Some(Window {
            samples: self.buf.make_contiguous(),
            index: self.windows - 1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn sample(stamp_ns: i64, x: f64, yaw: f64) -> AlignedSample {
        AlignedSample {
            stamp_ns,
            gyro: Vector3::new(x, 0.0, 0.0),
            accel: Vector3::new(0.0, 0.0, 9.81),
            orientation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        }
    }

    #[test]
    fn jittery_input_lands_on_a_uniform_grid() {
        let mut r = Resampler::new(200.0, 0.25);
        let mut out = Vec::new();
        // ~107 Hz with jitter; gyro x is a linear ramp of time, so interpolation is exact.
        let mut t = 1_000_000_000i64;
        for i in 0..500 {
            let jitter = [0, 700_000, -400_000, 1_100_000][i % 4];
            let stamp = t + jitter;
            r.push(sample(stamp, stamp as f64 * 1e-9, 0.0), &mut out)
                .unwrap();
            t += 9_345_794;
        }
        assert!(out.len() > 900);
        for w in out.windows(2) {
            assert_eq!(w[1].stamp_ns - w[0].stamp_ns, 5_000_000);
        }
        for s in &out {
            assert!((s.gyro.x - s.stamp_ns as f64 * 1e-9).abs() < 1e-9);
        }
    }

    #[test]
    fn orientation_is_slerped_between_samples() {
        let mut r = Resampler::new(200.0, 0.25);
        let mut out = Vec::new();
        r.push(sample(0, 0.0, 0.0), &mut out).unwrap();
        r.push(sample(10_000_000, 0.0, 0.2), &mut out).unwrap();
        assert_eq!(out.len(), 3);
        assert!((crate::align::yaw(&out[1].orientation) - 0.1).abs() < 1e-12);
        // Between close orientations too the result is a rotation (unit to rounding).
        for step in 1..200 {
            let t = 10_000_000 * (step + 1);
            r.push(sample(t, 0.3, 0.2 + step as f64 * 3e-4), &mut out)
                .unwrap();
        }
        for s in &out {
            assert!((s.orientation.quaternion().norm() - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn out_of_order_and_duplicate_stamps_are_refused() {
        let mut r = Resampler::new(200.0, 0.25);
        let mut out = Vec::new();
        r.push(sample(10, 0.0, 0.0), &mut out).unwrap();
        assert!(r.push(sample(10, 0.0, 0.0), &mut out).is_err());
        assert!(r.push(sample(5, 0.0, 0.0), &mut out).is_err());
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn a_long_hole_restarts_the_grid() {
        let mut r = Resampler::new(200.0, 0.25);
        let mut out = Vec::new();
        r.push(sample(0, 0.0, 0.0), &mut out).unwrap();
        let c = r.push(sample(400_000_000, 0.0, 0.0), &mut out).unwrap();
        assert_eq!(c, Continuity::Gap { seconds: 0.4 });
        assert_eq!(out.len(), 2, "nothing is interpolated across the hole");
    }

    #[test]
    fn windows_come_every_stride_once_full() {
        let mut w = Windower::new(200, 10);
        let mut ends = Vec::new();
        for i in 0..260 {
            if let Some(win) = w.push(sample(i * 5_000_000, i as f64, 0.0)) {
                assert_eq!(win.samples.len(), 200);
                ends.push(win.samples[199].gyro.x as i64);
            }
        }
        assert_eq!(ends, vec![199, 209, 219, 229, 239, 249, 259]);
    }
}
