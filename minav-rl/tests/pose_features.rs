//! Pose features: their norm, their cosine against the kernel they approximate, determinism, and
//! errors for bad poses or settings.

use minav_core::Pose2;
use minav_rl::{PoseFeatureConfig, PoseFeatures};
use ndarray::{Array2, array};
use proptest::prelude::*;

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

proptest! {
    /// Every pose's features have norm sqrt(1 + heading_weight): the position part is a unit
    /// vector and the heading part has norm sqrt(w), wherever the robot is.
    #[test]
    fn every_pose_has_the_same_norm(x in -50.0f64..50.0, y in -50.0f64..50.0, yaw in -7.0f64..7.0, w in 0.0f64..3.0) {
        let f = PoseFeatures::new(&PoseFeatureConfig { heading_weight: w, ..PoseFeatureConfig::default() }).unwrap();
        let v = f.of(&Pose2 { x, y, yaw });
        prop_assert_eq!(v.len(), f.dim());
        let norm = v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
        prop_assert!((norm - (1.0 + w).sqrt()).abs() < 1e-5, "norm {norm}");
    }
}

/// With many frequencies the cosine approaches the Gaussian-kernel formula the docs give.
#[test]
fn the_cosine_follows_the_kernel() {
    let c = PoseFeatureConfig { frequencies: 4096, ..PoseFeatureConfig::default() };
    let f = PoseFeatures::new(&c).unwrap();
    let base = Pose2 { x: 1.0, y: -2.0, yaw: 0.3 };
    for (dx, dy, dyaw) in [(0.0, 0.0, 0.0), (0.3, 0.0, 0.0), (0.0, -0.5, 0.0), (0.2, 0.2, 1.0), (1.5, 0.0, 3.0)] {
        let other = Pose2 { x: base.x + dx, y: base.y + dy, yaw: base.yaw + dyaw };
        let got = cosine(&f.of(&base), &f.of(&other));
        let d2 = dx * dx + dy * dy;
        let w = c.heading_weight;
        let want = ((-c.sigma_rad_per_m.powi(2) * d2 / 2.0).exp() + w * f64::cos(dyaw)) / (1.0 + w);
        assert!((got - want).abs() < 0.03, "offset ({dx}, {dy}, {dyaw}): cosine {got}, kernel {want}");
    }
    // At the defaults the position part's cosine is 0.8 about 0.3 m away.
    let d = PoseFeatures::new(&PoseFeatureConfig::default()).unwrap();
    let near = cosine(&d.of(&base), &d.of(&Pose2 { x: base.x + 0.1, ..base }));
    let far = cosine(&d.of(&base), &d.of(&Pose2 { x: base.x + 1.0, ..base }));
    assert!(near > 0.9 && far < 0.5, "0.1 m: {near}, 1 m: {far}");
}

#[test]
fn embedding_is_seeded_and_checks_its_input() {
    let poses = array![[0.0f32, 0.0, 0.0], [1.0, 2.0, -1.0], [3.5, -1.0, 2.0]];
    let c = PoseFeatureConfig { position_inputs: true, ..PoseFeatureConfig::default() };
    let a = PoseFeatures::new(&c).unwrap().embed(poses.view()).unwrap();
    let b = PoseFeatures::new(&c).unwrap().embed(poses.view()).unwrap();
    assert_eq!(a, b, "same seed, same features");
    assert_eq!(a.dim(), (3, 36));
    assert_eq!(a.row(1).as_slice().unwrap(), PoseFeatures::new(&c).unwrap().of(&Pose2 { x: 1.0, y: 2.0, yaw: -1.0 }));
    let other = PoseFeatures::new(&PoseFeatureConfig { seed: 1, ..c }).unwrap().embed(poses.view()).unwrap();
    assert_ne!(a, other, "another seed draws other frequencies");

    let f = PoseFeatures::new(&c).unwrap();
    let err = f.embed(Array2::<f32>::zeros((4, 2)).view()).unwrap_err().to_string();
    assert!(err.contains("poses") && err.contains("(4, 2)"), "{err}");
    let mut bad = poses.clone();
    bad[[2, 1]] = f32::NAN;
    let err = f.embed(bad.view()).unwrap_err().to_string();
    assert!(err.contains("poses") && err.contains('7'), "{err}");
    for (bad, field) in [
        (PoseFeatureConfig { frequencies: 0, ..c }, "frequencies"),
        (PoseFeatureConfig { sigma_rad_per_m: 0.0, ..c }, "sigma_rad_per_m"),
        (PoseFeatureConfig { heading_weight: f64::NAN, ..c }, "heading_weight"),
    ] {
        let err = PoseFeatures::new(&bad).unwrap_err().to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
}
