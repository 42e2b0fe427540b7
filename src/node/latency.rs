//! The node's own latency (IMU message received by DDS -> its odometry published), kept in a
//! fixed-size histogram so a node that runs for days does not grow.

use std::time::Duration;

/// Buckets grow by 2 %: percentiles are good to about 1 %, from 1 us to over 100 s.
const GROWTH: f64 = 1.02;
const BUCKETS: usize = 960;

#[derive(Debug, Clone)]
pub struct Latency {
    counts: Vec<u64>,
    total: u64,
}

impl Default for Latency {
    fn default() -> Self {
        Latency {
            counts: vec![0; BUCKETS],
            total: 0,
        }
    }
}

impl Latency {
    pub fn record(&mut self, d: Duration) {
        let us = d.as_secs_f64() * 1e6;
        let bucket = if us <= 1.0 {
            0
        } else {
            ((us.ln() / GROWTH.ln()) as usize + 1).min(BUCKETS - 1)
        };
        self.counts[bucket] += 1;
        self.total += 1;
    }

    /// Adds `other`'s outputs (the streams of one node, for its shutdown line).
    pub fn merge(&mut self, other: &Latency) {
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
        self.total += other.total;
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    /// The `q` quantile (0..=1), as its bucket's upper edge.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        if self.total == 0 {
            return None;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        let bucket = self
            .counts
            .iter()
            .position(|&c| {
                seen += c;
                seen >= rank
            })
            .unwrap_or(BUCKETS - 1);
        Some(Duration::from_secs_f64(GROWTH.powi(bucket as i32) * 1e-6))
    }

    /// `p50 1.23 ms, p99 4.56 ms over N outputs`, for the log.
    pub fn summary(&self) -> String {
        match (self.quantile(0.5), self.quantile(0.99)) {
            (Some(p50), Some(p99)) => format!(
                "p50 {:.3} ms, p99 {:.3} ms over {} outputs",
                p50.as_secs_f64() * 1e3,
                p99.as_secs_f64() * 1e3,
                self.total
            ),
            _ => "no outputs".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_within_two_percent() {
        let mut l = Latency::default();
        assert_eq!(l.quantile(0.5), None);
        for us in 1..=1000u64 {
            l.record(Duration::from_micros(us * 10));
        }
        let p50 = l.quantile(0.5).unwrap().as_secs_f64() * 1e6;
        let p99 = l.quantile(0.99).unwrap().as_secs_f64() * 1e6;
        assert!((p50 / 5000.0 - 1.0).abs() < 0.021, "{p50}");
        assert!((p99 / 9900.0 - 1.0).abs() < 0.021, "{p99}");
        assert_eq!(l.count(), 1000);
    }
}
