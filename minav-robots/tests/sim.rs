//! The simulator: walls are never entered, LiDAR and T* match geometry, renders are
//! place-specific and repeatable, and everything is deterministic under a seed.

use minav_core::testing::check_robot;
use minav_core::{Action, Pose2, Robot};
use minav_robots::sim::{Layout, LidarConfig, SimConfig, SimRobot};
use proptest::prelude::*;
use rand::SeedableRng;

fn sim_in(text: &str, config: SimConfig) -> SimRobot {
    SimRobot::with_layout(Layout::parse("test", text).unwrap(), config).unwrap()
}

const ROOM: &str = "#######\n#.....#\n#.....#\n#.....#\n#######\n";

#[test]
fn the_simulator_passes_the_conformance_kit() {
    for layout in ["simple", "standard", "complex"] {
        let mut sim = SimRobot::new(SimConfig { layout: layout.into(), ..SimConfig::default() }).unwrap();
        check_robot(&mut sim, 40).unwrap_or_else(|v| panic!("{layout}: {v}"));
    }
}

#[test]
fn lidar_distances_match_the_room_geometry() {
    // The room's free area is x in [1, 6], y in [1, 4]; put the robot at (2, 2.5) facing east.
    let sim = sim_in(
        ROOM,
        SimConfig {
            lidar: LidarConfig { rays: 4, max_range_m: 10.0 },
            start: Some(Pose2::new(2.0, 2.5, 0.0)),
            ..SimConfig::default()
        },
    );
    let scan = sim.scan_at(&sim.true_pose());
    let expected = [4.0, 1.5, 1.0, 1.5]; // front (east), left (north), back (west), right (south)
    for (got, want) in scan.ranges_m.iter().zip(expected) {
        assert!((f64::from(*got) - want).abs() < 1e-5, "{:?}", scan.ranges_m);
    }
    // Rotating the robot rotates the scan.
    let turned = sim.scan_at(&Pose2::new(2.0, 2.5, std::f64::consts::FRAC_PI_2));
    assert!(
        (turned.ranges_m[0] - 1.5).abs() < 1e-5 && (turned.ranges_m[1] - 1.0).abs() < 1e-5,
        "{:?}",
        turned.ranges_m
    );
    // Out of range reads infinity.
    let short = sim_in(
        ROOM,
        SimConfig {
            lidar: LidarConfig { rays: 4, max_range_m: 1.2 },
            start: Some(Pose2::new(2.0, 2.5, 0.0)),
            ..SimConfig::default()
        },
    );
    let s = short.scan_at(&short.true_pose());
    assert!(s.ranges_m[0].is_infinite() && (s.ranges_m[2] - 1.0).abs() < 1e-5);
}

#[test]
fn shortest_paths_on_layouts_with_known_answers() {
    let corridor = "##########\n#........#\n##########\n";
    let sim = sim_in(corridor, SimConfig::default());
    let (a, b) = (Pose2::new(1.5, 1.5, 0.0), Pose2::new(8.5, 1.5, 0.0));
    assert!((sim.shortest_path_m(&a, &b).unwrap() - 7.0).abs() < 1e-9);
    assert!((sim.shortest_time_s(&a, &b).unwrap() - 14.0).abs() < 1e-9, "T* = 7 m / 0.5 m/s");
    // An L-shaped corridor one cell wide: the shortest path hugs the inner corner at the robot's
    // radius. From (1.5, 1.5) east, then north to (4.5, 3.5). Inner corner at
    // (4, 2); the path is tangent lines from each end to a circle of radius 0.2 around it plus the
    // arc between them.
    let l = "######\n####.#\n####.#\n#....#\n######\n";
    let sim = sim_in(l, SimConfig::default());
    let (a, b) = (Pose2::new(1.5, 1.5, 0.0), Pose2::new(4.5, 3.5, 0.0));
    let want = l_corridor_length((1.5, 1.5), (4.5, 3.5), (4.0, 2.0), 0.2);
    let got = sim.shortest_path_m(&a, &b).unwrap();
    // The planner returns a polyline, which cannot follow the arc exactly: it is never shorter
    // than the true path, and within 2% of it here.
    assert!(got >= want - 1e-9 && (got - want) / want < 0.02, "L corridor: {got} vs analytic {want}");
    // Disconnected regions and blocked ends give None.
    let two = "#######\n#..#..#\n#######\n";
    let sim = sim_in(two, SimConfig::default());
    assert!(sim.shortest_path_m(&Pose2::new(1.5, 1.5, 0.0), &Pose2::new(4.5, 1.5, 0.0)).is_none());
    assert!(sim.shortest_path_m(&Pose2::new(1.5, 1.5, 0.0), &Pose2::new(1.05, 1.5, 0.0)).is_none());
}

/// Tangent-arc-tangent length around a corner point `c` with clearance `r`.
fn l_corridor_length(a: (f64, f64), b: (f64, f64), c: (f64, f64), r: f64) -> f64 {
    let tangent = |p: (f64, f64)| {
        let d = (p.0 - c.0).hypot(p.1 - c.1);
        ((d * d - r * r).sqrt(), (p.1 - c.1).atan2(p.0 - c.0), (r / d).acos())
    };
    let (ta, angle_a, off_a) = tangent(a);
    let (tb, angle_b, off_b) = tangent(b);
    // Tangent points on the side facing the corridor's inside corner (below-right of the path).
    let pa = angle_a + off_a;
    let pb = angle_b - off_b;
    let arc = (pa - pb).abs();
    ta + tb + r * arc.min(std::f64::consts::TAU - arc)
}

#[test]
fn renders_are_place_specific_and_repeatable() {
    let sim = SimRobot::new(SimConfig { layout: "standard".into(), ..SimConfig::default() }).unwrap();
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(4);
    for _ in 0..20 {
        let (p, q) = (sim.random_free_pose(&mut rng, 0.0), sim.random_free_pose(&mut rng, 0.0));
        let (a, b) = (sim.render(&p), sim.render(&p));
        assert_eq!(a, b, "the same pose renders identically");
        if p.distance(&q) > 0.5 || (p.yaw - q.yaw).abs() > 0.5 {
            assert_ne!(a, sim.render(&q), "different places look different");
        }
    }
    // Turning in place changes the view.
    let p = Pose2::new(2.5, 8.5, 0.0);
    assert_ne!(sim.render(&p), sim.render(&Pose2::new(p.x, p.y, 1.0)));
}

fn drive(sim: &mut SimRobot, actions: &[[f32; 3]]) -> Vec<(Pose2, Vec<u8>)> {
    let mut out = vec![];
    for a in actions {
        let obs = sim.observe().unwrap();
        sim.command(Action::from_array(*a).unwrap()).unwrap();
        let t = sim.now_s() + 0.2;
        sim.wait_until(t).unwrap();
        out.push((sim.true_pose(), obs.frame.into_bytes()));
    }
    out
}

#[test]
fn same_seed_same_bytes_with_every_noise_on() {
    let cfg = SimConfig {
        layout: "standard".into(),
        actuation_noise: 0.1,
        odometry_drift: 0.05,
        seed: 9,
        camera: minav_robots::sim::CameraConfig { lighting_noise: 0.1, ..Default::default() },
        ..SimConfig::default()
    };
    let actions: Vec<[f32; 3]> = (0..60)
        .map(|i| [((i as f32) * 0.3).sin(), ((i as f32) * 0.17).cos() * 0.5, ((i as f32) * 0.11).sin()])
        .collect();
    let a = drive(&mut SimRobot::new(cfg.clone()).unwrap(), &actions);
    let b = drive(&mut SimRobot::new(cfg.clone()).unwrap(), &actions);
    assert_eq!(a, b);
    let c = drive(&mut SimRobot::new(SimConfig { seed: 10, ..cfg }).unwrap(), &actions);
    assert_ne!(a, c, "another seed gives other noise");
}

#[test]
fn odometry_drifts_only_when_asked() {
    let actions: Vec<[f32; 3]> = (0..50).map(|i| [0.6, 0.0, ((i as f32) * 0.2).sin() * 0.3]).collect();
    let mut exact = SimRobot::new(SimConfig::default()).unwrap();
    drive(&mut exact, &actions);
    assert!(exact.odometry().distance(&exact.true_pose()) < 1e-9);
    let mut drifting = SimRobot::new(SimConfig { odometry_drift: 0.1, ..SimConfig::default() }).unwrap();
    drive(&mut drifting, &actions);
    assert!(drifting.odometry().distance(&drifting.true_pose()) > 1e-4);
}

/// An odometry model drifts the odometry and nothing else: the same truth and the same images
/// under every model, odometry off the truth (and further with a harsher model), and pushing
/// into a wall counted as motion where the model slips.
#[test]
fn odometry_models_drift_only_the_odometry() {
    use minav_robots::sim::OdometryModel;
    let actions: Vec<[f32; 3]> = (0..150).map(|i| [0.6, 0.0, ((i as f32) * 0.1).sin() * 0.4]).collect();
    let run = |odometry| {
        let mut sim =
            SimRobot::new(SimConfig { layout: "standard".into(), odometry, seed: 4, ..SimConfig::default() }).unwrap();
        let seen = drive(&mut sim, &actions);
        (seen, sim.odometry().distance(&sim.true_pose()))
    };
    let (exact, off_exact) = run(OdometryModel::exact());
    assert!(off_exact < 1e-9, "exact odometry is the truth");
    let (go2, off_go2) = run(OdometryModel::go2());
    let (harsh, off_harsh) = run(OdometryModel::harsh());
    assert!(exact == go2 && exact == harsh, "the truth and the images do not depend on the odometry model");
    assert!(off_go2 > 1e-3 && off_harsh > off_go2, "go2 {off_go2} m, harsh {off_harsh} m off the truth");
    // Facing a wall at 0.5 m (the room's east wall at x = 6), driving on: nothing moves, but
    // slipping odometry counts half the push.
    let push = |odometry| {
        let start = Pose2::new(5.5, 2.5, 0.0);
        let mut sim = sim_in(ROOM, SimConfig { odometry, start: Some(start), ..SimConfig::default() });
        drive(&mut sim, &[[1.0, 0.0, 0.0]; 10]);
        (sim.true_pose().x, sim.odometry().x)
    };
    let slip = OdometryModel { wall_slip: 0.5, ..OdometryModel::exact() };
    let ((t_exact, o_exact), (t_slip, o_slip)) = (push(OdometryModel::exact()), push(slip));
    assert!(t_exact < 5.81 && t_slip == t_exact, "the wall stops the robot at {t_exact}");
    assert!(o_exact == t_exact && o_slip > t_slip + 0.2, "slipping odometry at {o_slip}, the robot at {t_slip}");
}

#[test]
fn bad_configs_are_named() {
    let err =
        SimRobot::new(SimConfig { layout: "nowhere.txt".into(), ..SimConfig::default() }).unwrap_err().to_string();
    assert!(err.contains("nowhere.txt"), "{err}");
    let err = SimRobot::new(SimConfig { radius_m: 0.7, ..SimConfig::default() }).unwrap_err().to_string();
    assert!(err.contains("radius_m"), "{err}");
    let err = SimRobot::new(SimConfig { start: Some(Pose2::new(0.5, 0.5, 0.0)), ..SimConfig::default() })
        .unwrap_err()
        .to_string();
    assert!(err.contains("start"), "{err}");
    assert!(serde_json::from_str::<SimConfig>(r#"{"layuot": "simple"}"#).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]
    /// Under random commands the disc never overlaps a wall, in every built-in layout.
    #[test]
    fn the_robot_never_enters_a_wall(
        layout in proptest::sample::select(vec!["simple", "standard", "complex"]),
        actions in proptest::collection::vec(minav_core::testing::strategies::action(), 1..80),
        noise in 0.0f64..0.3,
        seed in any::<u64>(),
    ) {
        let mut sim = SimRobot::new(SimConfig { layout: layout.into(), actuation_noise: noise, seed, ..SimConfig::default() }).unwrap();
        let r = sim.config().radius_m;
        for a in actions {
            sim.command(a).unwrap();
            for k in 1..=10 {
                let t = sim.now_s() + 0.02;
                sim.wait_until(t).unwrap();
                let p = sim.true_pose();
                prop_assert!(sim.grid().clearance(p.x, p.y) >= r - 1e-9, "step {}: clearance {} < radius at {:?}", k, sim.grid().clearance(p.x, p.y), p);
            }
        }
    }
}
