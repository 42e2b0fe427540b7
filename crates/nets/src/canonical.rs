//! The window's canonical heading: a direction computed from the window's own data that turns
//! with it, so a network that sees every window turned onto it, and whose output is turned back,
//! is exactly equivariant to yaw in one pass (the yaw ensemble is only equivariant to its own
//! turns, at one pass per turn).
//!
//! The direction is that of the covariance of the horizontal acceleration with the vertical,
//! `sum_t a_xy(t) (a_z(t) - mean a_z)`: a walker's forward acceleration keeps a phase to the
//! vertical bounce of each step, so it leans toward the walking axis. Any yaw-covariant
//! direction would make the network equivariant; a telling one leaves it less to learn.

use nalgebra::{UnitComplex, Vector2};

/// The accelerometer's channels of a channel-major window ([`crate::inputs::Inputs`]).
const AX: usize = 3;
const AY: usize = 4;
const AZ: usize = 5;

/// The canonical heading of the channel-major window `x` of `n` samples.
pub fn heading(x: &[f32], n: usize) -> UnitComplex<f64> {
    let channel = |c: usize| &x[c * n..(c + 1) * n];
    let az = channel(AZ);
    let mean = az.iter().map(|&v| v as f64).sum::<f64>() / n.max(1) as f64;
    let d = channel(AX)
        .iter()
        .zip(channel(AY))
        .zip(az)
        .fold(Vector2::zeros(), |d, ((&ax, &ay), &az)| {
            d + Vector2::new(ax as f64, ay as f64) * (az as f64 - mean)
        });
    UnitComplex::new(d.y.atan2(d.x))
}

/// Turns the horizontal channels of every vector of the window `x` (`n` samples) by `turn`.
pub fn turn(x: &mut [f32], n: usize, turn: UnitComplex<f64>) {
    for v in 0..x.len() / (3 * n) {
        let (cx, cy) = (3 * v, 3 * v + 1);
        for t in 0..n {
            let v = turn * Vector2::new(x[cx * n + t] as f64, x[cy * n + t] as f64);
            x[cx * n + t] = v.x as f32;
            x[cy * n + t] = v.y as f32;
        }
    }
}

/// Turns the window onto its canonical heading; returns that heading, which turns the network's
/// output back into the window's frame.
pub fn canonicalise(x: &mut [f32], n: usize) -> UnitComplex<f64> {
    let h = heading(x, n);
    turn(x, n, h.inverse());
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window with a forward bounce: forward acceleration in phase with the vertical.
    fn walking(n: usize, direction: f64) -> Vec<f32> {
        let mut x = vec![0.0f32; 6 * n];
        for t in 0..n {
            let phase = (t as f64 * 0.2).sin();
            let s = (t as f64 * 0.37).cos();
            let (c, si) = (direction.cos(), direction.sin());
            let (fwd, side) = (1.5 * phase, 0.8 * s);
            x[t] = (0.3 * s) as f32;
            x[n + t] = (0.1 * phase) as f32;
            x[2 * n + t] = 0.05;
            x[AX * n + t] = (fwd * c - side * si) as f32;
            x[AY * n + t] = (fwd * si + side * c) as f32;
            x[AZ * n + t] = (9.81 + 2.0 * phase) as f32;
        }
        x
    }

    /// A turn turns the phone's axes as it turns the gyro and accelerometer, and leaves every
    /// vertical channel alone.
    #[test]
    fn a_turn_turns_every_vector_of_the_window() {
        let n = 4;
        let mut x: Vec<f32> = (0..15 * n).map(|i| (i % 7) as f32 - 3.0).collect();
        let before = x.clone();
        let q = UnitComplex::new(0.9);
        turn(&mut x, n, q);
        for v in 0..5 {
            for t in 0..n {
                let at = |x: &[f32], c: usize| x[(3 * v + c) * n + t] as f64;
                let want = q * Vector2::new(at(&before, 0), at(&before, 1));
                assert!((Vector2::new(at(&x, 0), at(&x, 1)) - want).norm() < 1e-5);
                assert_eq!(at(&x, 2), at(&before, 2));
            }
        }
    }

    /// The heading follows the walking direction and turns with the window, so the
    /// canonical window is the same whichever way the window was turned.
    #[test]
    fn canonical_window_does_not_depend_on_the_windows_yaw() {
        let n = 200;
        let base = walking(n, 0.0);
        assert!(
            heading(&base, n).angle().abs() < 0.05,
            "{}",
            heading(&base, n).angle()
        );
        let mut canonical = base.clone();
        canonicalise(&mut canonical, n);
        for yaw in [0.7, -2.0, 3.0] {
            let mut turned = base.clone();
            turn(&mut turned, n, UnitComplex::new(yaw));
            let h = canonicalise(&mut turned, n);
            let d = (h.angle() - heading(&base, n).angle() - yaw).rem_euclid(std::f64::consts::TAU);
            assert!(
                d.min(std::f64::consts::TAU - d) < 1e-5,
                "{yaw}: {}",
                h.angle()
            );
            for (a, b) in turned.iter().zip(&canonical) {
                assert!((a - b).abs() < 1e-4, "{yaw}: {a} vs {b}");
            }
        }
    }
}
