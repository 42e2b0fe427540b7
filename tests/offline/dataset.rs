//! Training targets on real bags: integrated like the pipeline's outputs they must track the
//! ground truth, so inputs, targets and the evaluation share one frame.

use crate::common;

use inertial_odometry::bag::Topics;
use inertial_odometry::dataset::Sequence;
use inertial_odometry::eval::{EvalConfig, evaluate};
use inertial_odometry::pipeline::{Estimate, PipelineConfig};

#[test]
#[ignore = "full tier: ../shared/data"]
fn perfect_velocities_reproduce_the_ground_truth() {
    let config = PipelineConfig::default();
    for bag in common::val_bags() {
        let s = Sequence::load(&bag, &Topics::default(), &config).unwrap();
        let period = 5_000_000;
        let starts = s.window_starts(config.window, config.stride, period);
        let velocities: Vec<_> = starts
            .iter()
            .map(|&i| s.target(i, config.window, period).unwrap())
            .collect();
        let estimates = s.estimates(&starts, &velocities, config.window);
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
        // once it has settled (tens of degrees over two minutes in some of these bags).
        // Window means smooth the phone's sway out of the path, and little else.
        // In each window's own frame nothing is left but interpolation: eval and targets agree.
        assert!(m.vel_rmse_window < 0.02, "{}: {m:?}", s.name);
        let ratio = m.length / m.gt_length;
        assert!((0.8..=1.0).contains(&ratio), "{}: {m:?}", s.name);
        // The game rotation vector of Jakob_Nexus5_Dist_Texting turns ~110 degrees against the
        // mocap in its first 3 s, while its AHRS settles: aligned after that, perfect
        // velocities beat standing still there too.
        assert!(m.ate < 0.7 * zero.ate, "{}: {m:?} vs {zero:?}", s.name);
        assert!(
            m.vel_rmse < 0.7 * zero.vel_rmse,
            "{}: {m:?} vs {zero:?}",
            s.name
        );
    }
}
