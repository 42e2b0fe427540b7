//! Training targets on real bags: integrated like the pipeline's outputs they must track the
//! ground truth, so inputs, targets and the evaluation share one frame.

mod common;

use inertial_odometry::dataset::Sequence;
use inertial_odometry::eval::{EvalConfig, evaluate};
use inertial_odometry::integrate::Integrator;
use inertial_odometry::pipeline::{Estimate, PipelineConfig};
use inertial_odometry::replay::Topics;

#[test]
fn perfect_velocities_reproduce_the_ground_truth() {
    let config = PipelineConfig::default();
    for bag in common::val_bags() {
        let s = Sequence::load(&bag, &Topics::default(), &config).unwrap();
        let period = 5_000_000;
        let mut integrator = Integrator::default();
        let estimates: Vec<Estimate> = s
            .window_starts(config.window, config.stride, period)
            .into_iter()
            .map(|start| {
                let velocity = s.target(start, config.window, period).unwrap();
                let first = s.samples[start].stamp_ns;
                let last = s.samples[start + config.window - 1].stamp_ns;
                let stamp_ns = first + (last - first) / 2;
                Estimate {
                    stamp_ns,
                    window_first_ns: first,
                    window_last_ns: last,
                    velocity,
                    position: integrator.step(stamp_ns, velocity),
                    orientation: s.samples[start + config.window / 2].orientation,
                    distance: integrator.distance(),
                }
            })
            .collect();
        let m = evaluate(&estimates, &s.ground_truth, &EvalConfig::default())
            .unwrap()
            .metrics;
        let still: Vec<Estimate> = estimates
            .iter()
            .map(|e| Estimate {
                velocity: Default::default(),
                position: Default::default(),
                ..*e
            })
            .collect();
        let zero = evaluate(&still, &s.ground_truth, &EvalConfig::default())
            .unwrap()
            .metrics;
        // What remains is the game rotation vector's yaw drift against RoNIN's single alignment
        // at the first output (tens of degrees over two minutes in some of these bags).
        // Window means smooth the phone's sway out of the path, and little else.
        let ratio = m.length / m.gt_length;
        assert!((0.8..=1.0).contains(&ratio), "{}: {m:?}", s.name);
        // The game rotation vector of Jakob_Nexus5_Dist_Texting turns ~110 degrees against the
        // mocap in its first 3 s, so RoNIN's alignment at the first output misleads every
        // method that moves there; on the others perfect velocities beat standing still.
        if s.name != "Jakob_Nexus5_Dist_Texting" {
            assert!(m.ate < 0.7 * zero.ate, "{}: {m:?} vs {zero:?}", s.name);
            assert!(
                m.vel_rmse < 0.7 * zero.vel_rmse,
                "{}: {m:?} vs {zero:?}",
                s.name
            );
        }
    }
}
