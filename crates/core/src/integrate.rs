//! Velocity to position, the paper's equation 3: p_k = p_{k-1} + v_k (t_k - t_{k-1}).

use nalgebra::Vector2;

#[derive(Debug, Clone, Default)]
pub struct Integrator {
    position: Vector2<f64>,
    last_ns: Option<i64>,
    distance: f64,
    travel: Travel,
}

/// How much motion has been integrated: what the position error grows with
/// ([`crate::uncertainty::Drift::variance`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Travel {
    /// Seconds integrated.
    pub seconds: f64,
    /// The integral of the squared speed over them, m^2/s.
    pub speed_sq: f64,
}

impl std::ops::Sub for Travel {
    type Output = Travel;

    fn sub(self, earlier: Travel) -> Travel {
        Travel {
            seconds: self.seconds - earlier.seconds,
            speed_sq: self.speed_sq - earlier.speed_sq,
        }
    }
}

impl Integrator {
    /// Advances to `stamp_ns` with velocity `v` and returns the new position. The first output
    /// (and the first after [`hold`](Self::hold)) keeps the position: odometry never jumps.
    pub fn step(&mut self, stamp_ns: i64, v: Vector2<f64>) -> Vector2<f64> {
        if let Some(last) = self.last_ns {
            let dt = (stamp_ns - last) as f64 * 1e-9;
            let d = v * dt;
            self.position += d;
            self.distance += d.norm();
            self.travel.seconds += dt;
            self.travel.speed_sq += v.norm_squared() * dt;
        }
        self.last_ns = Some(stamp_ns);
        self.position
    }

    /// The stream had a hole: do not integrate across it.
    pub fn hold(&mut self) {
        self.last_ns = None;
    }

    /// Path length travelled so far, m.
    pub fn distance(&self) -> f64 {
        self.distance
    }

    pub fn travel(&self) -> Travel {
        self.travel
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
        // Two steps of 50 and 100 ms at |v|^2 = 5; the hole is not counted.
        let t = i.travel();
        assert!((t.seconds - 0.15).abs() < 1e-12 && (t.speed_sq - 0.75).abs() < 1e-12);
    }
}
