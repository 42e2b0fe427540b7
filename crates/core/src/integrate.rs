//! Velocity to position, the paper's equation 3: p_k = p_{k-1} + v_k (t_k - t_{k-1}).

use nalgebra::Vector2;

#[derive(Debug, Clone, Default)]
pub struct Integrator {
    position: Vector2<f64>,
    last_ns: Option<i64>,
    distance: f64,
}

impl Integrator {
    /// Advances to `stamp_ns` with velocity `v` and returns the new position. The first output
    /// (and the first after [`hold`](Self::hold)) keeps the position: odometry never jumps.
    pub fn step(&mut self, stamp_ns: i64, v: Vector2<f64>) -> Vector2<f64> {
        if let Some(last) = self.last_ns {
            let d = v * ((stamp_ns - last) as f64 * 1e-9);
            self.position += d;
            self.distance += d.norm();
        }
        self.last_ns = Some(stamp_ns);
        self.position
    }

    /// The stream had a hole: do not integrate across it.
    pub fn hold(&mut self) {
        self.last_ns = None;
    }

    /// Path length travelled so far, m (pose uncertainty grows with it).
    pub fn distance(&self) -> f64 {
        self.distance
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integrates_and_holds_across_holes() {
        let mut i = Integrator::default();
        let v = Vector2::new(1.0, -2.0);
        assert_eq!(i.step(0, v), Vector2::zeros());
        assert_eq!(i.step(50_000_000, v), Vector2::new(0.05, -0.1));
        i.hold();
        assert_eq!(i.step(5_000_000_000, v), Vector2::new(0.05, -0.1));
        let p = i.step(5_100_000_000, v);
        assert!((p - Vector2::new(0.15, -0.3)).norm() < 1e-12);
        assert!((i.distance() - 0.15 * 5f64.sqrt()).abs() < 1e-12);
    }
}
