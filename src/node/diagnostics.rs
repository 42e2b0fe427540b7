//! `/diagnostics` (`diagnostic_msgs/DiagnosticArray`), once a `node.diagnostics_period`: the
//! input's rate and faults and the node's own latency, where a monitoring stack sees them, with
//! a level by the thresholds documented in docs/node.md.

use std::time::{Duration, Instant};

use crate::msgs::{self, DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::pipeline::Counters;

use super::latency::Latency;

/// What the thresholds compare against.
#[derive(Debug, Clone, PartialEq)]
pub struct Thresholds {
    /// Below this input rate (messages a second over the period), WARN.
    pub min_rate_hz: f64,
    /// A latency p99 over the period above this (the time between two outputs), WARN: the node
    /// falls behind its input.
    pub max_latency: Duration,
    /// No IMU for this long (or none yet this long after start-up), ERROR.
    pub silence: Duration,
}

/// The counts of a run so far; a period's are the difference of two.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Totals {
    pub imu_messages: u64,
    pub unreadable: u64,
    pub counters: Counters,
    pub odometry_published: u64,
    pub publish_errors: u64,
}

/// One period's figures, judged by [`assess`].
#[derive(Debug, Clone, PartialEq)]
pub struct Period {
    pub seconds: f64,
    pub now: Totals,
    pub before: Totals,
    pub latency_p50: Option<Duration>,
    pub latency_p99: Option<Duration>,
    /// Since the last IMU message, or since start-up if none came yet.
    pub silent_for: Duration,
    pub any_imu_yet: bool,
}

impl Period {
    fn rate_hz(&self) -> f64 {
        (self.now.imu_messages - self.before.imu_messages) as f64 / self.seconds.max(1e-9)
    }

    fn dropped(&self) -> u64 {
        self.now.counters.dropped() - self.before.counters.dropped()
    }
}

/// The level and the message: ERROR when the input is silent; WARN for samples dropped or
/// unreadable, a hole or clock jump, a rate under the minimum or a latency over the maximum in
/// this period; else OK.
pub fn assess(p: &Period, t: &Thresholds) -> (u8, String) {
    if p.silent_for >= t.silence {
        let what = if p.any_imu_yet {
            "no IMU message"
        } else {
            "no IMU message yet"
        };
        return (
            DiagnosticStatus::ERROR,
            format!("{what} for {:.0} s", p.silent_for.as_secs_f64()),
        );
    }
    let (n, b) = (&p.now.counters, &p.before.counters);
    let mut faults = Vec::new();
    if p.dropped() > 0 {
        faults.push(format!(
            "{} samples dropped (non-finite {}, no orientation {}, out of order {})",
            p.dropped(),
            n.non_finite - b.non_finite,
            n.no_orientation - b.no_orientation,
            n.out_of_order - b.out_of_order
        ));
    }
    let unreadable = p.now.unreadable - p.before.unreadable;
    if unreadable > 0 {
        faults.push(format!("{unreadable} unreadable messages"));
    }
    if n.gaps > b.gaps || n.clock_jumps > b.clock_jumps {
        faults.push(format!(
            "{} holes, {} clock jumps",
            n.gaps - b.gaps,
            n.clock_jumps - b.clock_jumps
        ));
    }
    if p.any_imu_yet && p.rate_hz() < t.min_rate_hz {
        faults.push(format!(
            "input {:.1} Hz, under {} Hz",
            p.rate_hz(),
            t.min_rate_hz
        ));
    }
    if let Some(p99) = p.latency_p99.filter(|l| *l > t.max_latency) {
        faults.push(format!(
            "latency p99 {:.1} ms, over {:.1} ms",
            ms(p99),
            ms(t.max_latency)
        ));
    }
    if p.now.publish_errors > p.before.publish_errors {
        faults.push(format!(
            "{} publish errors",
            p.now.publish_errors - p.before.publish_errors
        ));
    }
    if faults.is_empty() {
        let message = if p.any_imu_yet {
            "running"
        } else {
            "waiting for IMU"
        };
        (DiagnosticStatus::OK, message.into())
    } else {
        (DiagnosticStatus::WARN, faults.join("; "))
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Keeps what one report needs between reports.
pub struct Diagnostics {
    name: String,
    method: String,
    thresholds: Thresholds,
    period: Duration,
    started: Instant,
    last_report: Instant,
    last_imu: Option<Instant>,
    before: Totals,
    latency: Latency,
    hardware_id: String,
}

impl Diagnostics {
    /// `name`: the node's fully qualified name; `period`: between reports.
    pub fn new(name: &str, method: &str, thresholds: Thresholds, period: Duration) -> Self {
        let now = Instant::now();
        Diagnostics {
            name: format!("{}: IMU odometry", name.trim_start_matches('/')),
            method: method.to_string(),
            thresholds,
            period,
            started: now,
            last_report: now,
            last_imu: None,
            before: Totals::default(),
            latency: Latency::default(),
            hardware_id: String::new(),
        }
    }

    /// An IMU message arrived at `at`, from the sensor in `frame_id`.
    pub fn imu(&mut self, at: Instant, frame_id: &str) {
        self.last_imu = Some(at);
        if self.hardware_id != frame_id {
            self.hardware_id = frame_id.to_string();
        }
    }

    pub fn latency(&mut self, d: Duration) {
        self.latency.record(d);
    }

    pub fn due(&self, now: Instant) -> bool {
        now.duration_since(self.last_report) >= self.period
    }

    /// The report of the period ending `now`, stamped `wall_ns` (diagnostics carry wall time);
    /// starts the next period.
    pub fn report(&mut self, totals: Totals, now: Instant, wall_ns: i64) -> DiagnosticArray {
        let period = Period {
            seconds: now.duration_since(self.last_report).as_secs_f64(),
            now: totals,
            before: self.before,
            latency_p50: self.latency.quantile(0.5),
            latency_p99: self.latency.quantile(0.99),
            silent_for: now.duration_since(self.last_imu.unwrap_or(self.started)),
            any_imu_yet: self.last_imu.is_some(),
        };
        let (level, message) = assess(&period, &self.thresholds);
        let c = &totals.counters;
        let accepted = c.accepted - self.before.counters.accepted;
        let by_ahrs = c.ahrs - self.before.counters.ahrs;
        let orientation = match (accepted, by_ahrs) {
            (0, _) => "none",
            (a, h) if h == a => "ahrs",
            (_, 0) => "message",
            _ => "ahrs and message",
        };
        let latency = |q: Option<Duration>| q.map_or("none".into(), |d| format!("{:.2}", ms(d)));
        let values = [
            ("method", self.method.clone()),
            ("orientation source", orientation.into()),
            ("input rate (Hz)", format!("{:.1}", period.rate_hz())),
            ("latency p50 (ms)", latency(period.latency_p50)),
            ("latency p99 (ms)", latency(period.latency_p99)),
            ("IMU messages", totals.imu_messages.to_string()),
            ("accepted", c.accepted.to_string()),
            ("dropped", c.dropped().to_string()),
            ("dropped non-finite", c.non_finite.to_string()),
            ("dropped no orientation", c.no_orientation.to_string()),
            ("dropped out of order", c.out_of_order.to_string()),
            ("unreadable", totals.unreadable.to_string()),
            ("holes", c.gaps.to_string()),
            ("clock jumps", c.clock_jumps.to_string()),
            ("saturated", c.saturated.to_string()),
            ("odometry published", totals.odometry_published.to_string()),
            ("publish errors", totals.publish_errors.to_string()),
        ]
        .into_iter()
        .map(|(key, value)| KeyValue {
            key: key.into(),
            value,
        })
        .collect();
        self.before = totals;
        self.last_report = now;
        self.latency = Latency::default();
        DiagnosticArray {
            header: msgs::Header::new(wall_ns, ""),
            status: vec![DiagnosticStatus {
                level,
                name: self.name.clone(),
                message,
                hardware_id: self.hardware_id.clone(),
                values,
            }],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn thresholds() -> Thresholds {
        Thresholds {
            min_rate_hz: 45.0,
            max_latency: Duration::from_millis(50),
            silence: Duration::from_secs(5),
        }
    }

    fn steady() -> Period {
        let before = Totals {
            imu_messages: 1000,
            counters: Counters {
                accepted: 1000,
                ..Counters::default()
            },
            ..Totals::default()
        };
        let mut now = before;
        now.imu_messages += 200;
        now.counters.accepted += 200;
        Period {
            seconds: 1.0,
            now,
            before,
            latency_p50: Some(Duration::from_millis(8)),
            latency_p99: Some(Duration::from_millis(14)),
            silent_for: Duration::from_millis(5),
            any_imu_yet: true,
        }
    }

    #[test]
    fn a_steady_stream_is_ok() {
        assert_eq!(
            assess(&steady(), &thresholds()),
            (DiagnosticStatus::OK, "running".into())
        );
    }

    #[test]
    fn faults_of_the_period_warn_and_are_named() {
        let mut p = steady();
        p.now.counters.non_finite += 3;
        p.now.counters.out_of_order += 1;
        p.now.counters.gaps += 1;
        let (level, message) = assess(&p, &thresholds());
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(
            message.contains("4 samples dropped (non-finite 3, no orientation 0, out of order 1)"),
            "{message}"
        );
        assert!(message.contains("1 holes"), "{message}");
        // Faults of earlier periods are not this one's.
        p.before = p.now;
        p.now.imu_messages += 200;
        assert_eq!(assess(&p, &thresholds()).0, DiagnosticStatus::OK);

        let mut slow = steady();
        slow.now.imu_messages = slow.before.imu_messages + 30;
        let (level, message) = assess(&slow, &thresholds());
        assert_eq!(level, DiagnosticStatus::WARN);
        assert!(message.contains("input 30.0 Hz, under 45 Hz"), "{message}");

        let mut late = steady();
        late.latency_p99 = Some(Duration::from_millis(80));
        assert!(
            assess(&late, &thresholds())
                .1
                .contains("latency p99 80.0 ms")
        );
    }

    #[test]
    fn silence_is_an_error() {
        let mut p = steady();
        p.now = p.before;
        p.silent_for = Duration::from_secs(6);
        assert_eq!(
            assess(&p, &thresholds()),
            (DiagnosticStatus::ERROR, "no IMU message for 6 s".into())
        );
        p.any_imu_yet = false;
        assert_eq!(assess(&p, &thresholds()).1, "no IMU message yet for 6 s");
        // Before then, waiting is fine.
        p.silent_for = Duration::from_secs(2);
        assert_eq!(
            assess(&p, &thresholds()),
            (DiagnosticStatus::OK, "waiting for IMU".into())
        );
    }

    #[test]
    fn a_report_carries_the_counts_and_starts_a_new_period() {
        let start = Instant::now();
        let mut d = Diagnostics::new(
            "/inertial_odometry",
            "ronin-resnet",
            thresholds(),
            Duration::from_secs(1),
        );
        d.imu(start, "phone");
        d.latency(Duration::from_millis(10));
        let mut totals = Totals {
            imu_messages: 100,
            ..Totals::default()
        };
        totals.counters.accepted = 99;
        totals.counters.ahrs = 99;
        totals.counters.non_finite = 1;
        let report = d.report(totals, start + Duration::from_millis(500), 7);
        let s = &report.status[0];
        assert_eq!(s.name, "inertial_odometry: IMU odometry");
        assert_eq!(s.hardware_id, "phone");
        assert_eq!(s.level, DiagnosticStatus::WARN);
        let value = |key: &str| {
            s.values
                .iter()
                .find(|kv| kv.key == key)
                .map(|kv| kv.value.clone())
                .unwrap_or_else(|| panic!("{key}"))
        };
        assert_eq!(value("dropped non-finite"), "1");
        assert_eq!(value("orientation source"), "ahrs");
        assert_eq!(value("input rate (Hz)"), "200.0");
        // The histogram's buckets are 2 % wide.
        let p50: f64 = value("latency p50 (ms)").parse().unwrap();
        assert!((p50 - 10.0).abs() < 0.3, "{p50}");
        assert_eq!(report.header.stamp.to_nanos(), 7);
        let next = d.report(totals, start + Duration::from_millis(1500), 8);
        assert_eq!(
            next.status[0].level,
            DiagnosticStatus::WARN,
            "no input: 0 Hz"
        );
        let s = &next.status[0];
        assert!(s.message.contains("input 0.0 Hz"), "{}", s.message);
        assert!(
            s.values
                .iter()
                .any(|kv| kv.key == "latency p99 (ms)" && kv.value == "none")
        );
    }
}
