//! The conformance kit's fake robot: the kinematics it promises, its box, its failures, and the
//! robot contract it passes.

use minav_core::testing::{FakeRobot, check_robot, strategies};
use minav_core::{Action, Error, Pose2, RgbImage, Robot, VelocityLimits};
use proptest::prelude::*;

#[test]
fn it_passes_the_robot_contract_bounded_or_not_blind_or_not() {
    check_robot(&mut FakeRobot::new(Pose2::new(0.0, 0.0, 0.0)), 50).unwrap();
    let mut boxed = FakeRobot::new(Pose2::new(0.5, 0.5, 1.0)).with_bounds([0.0, 0.0], [1.0, 1.0]);
    boxed.blind = true;
    check_robot(&mut boxed, 50).unwrap();
}

/// A command moves the body by velocity times `dt_s` in its own frame: forward along its
/// heading, left across it, and turns it.
#[test]
fn commands_move_the_body_in_its_own_frame() {
    let limits = VelocityLimits { vx_mps: 1.0, vy_mps: 0.5, wz_radps: 2.0 };
    let mut robot = FakeRobot::new(Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2)).with_limits(limits);
    robot.dt_s = 0.5;
    robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap();
    assert!(
        (robot.pose.x - 1.0).abs() < 1e-12 && (robot.pose.y - 2.5).abs() < 1e-12,
        "forward is +y: {:?}",
        robot.pose
    );
    robot.command(Action::new(0.0, 1.0, 0.0).unwrap()).unwrap();
    assert!((robot.pose.x - 0.75).abs() < 1e-12 && (robot.pose.y - 2.5).abs() < 1e-12, "left is -x: {:?}", robot.pose);
    robot.command(Action::new(0.0, 0.0, -0.5).unwrap()).unwrap();
    let turned = std::f64::consts::FRAC_PI_2 - 0.5;
    assert!((robot.pose.yaw - turned).abs() < 1e-12, "turned by -0.5 rad: {:?}", robot.pose);
    assert_eq!(robot.commands.len(), 3);
}

/// The view renders the frame from the pose; the clock moves only through `wait_until`; the
/// nearest obstacle is the box's nearest side; a robot told to go silent fails `observe` with a
/// robot error after that many observations, and counts its stops.
#[test]
fn observations_follow_the_pose_and_the_clock() {
    let mut robot = FakeRobot::new(Pose2::new(0.25, 0.5, 0.0))
        .with_bounds([0.0, 0.0], [2.0, 1.0])
        .with_view(|p| RgbImage::filled(2, 2, [(100.0 * p.x).round() as u8, 0, 0]));
    robot.silent_after = Some(2);
    assert_eq!(robot.bounds(), ([0.0, 0.0], [2.0, 1.0]));
    let a = robot.observe().unwrap();
    assert_eq!((a.timestamp_s, a.frame.pixel(0, 0)[0], a.nearest_obstacle_m), (0.0, 25, Some(0.25)));
    assert_eq!(a.pose, Some(Pose2::new(0.25, 0.5, 0.0)));
    robot.wait_until(0.7).unwrap();
    robot.wait_until(0.3).unwrap();
    assert_eq!(robot.now_s(), 0.7, "the clock never runs back");
    let b = robot.observe().unwrap();
    assert_eq!(b.timestamp_s, 0.7);
    let err = robot.observe().unwrap_err();
    assert!(matches!(err, Error::Robot(_)) && err.to_string().contains("after 2 observations"), "{err}");
    robot.stop().unwrap();
    assert_eq!((robot.observations, robot.stops), (2, 1));
    let unbounded = FakeRobot::new(Pose2::new(0.0, 0.0, 0.0)).observe().unwrap();
    assert_eq!(unbounded.nearest_obstacle_m, None);
}

#[test]
#[should_panic(expected = "each minimum <= its maximum")]
fn an_empty_box_is_the_tests_own_mistake() {
    let _ = FakeRobot::new(Pose2::new(0.0, 0.0, 0.0)).with_bounds([1.0, 0.0], [0.0, 1.0]);
}

proptest! {
    /// Whatever it is told, the body never leaves its box, its heading stays wrapped, and every
    /// command is recorded as given.
    #[test]
    fn the_body_stays_in_its_box(
        start in (0.0..3.0f64, 0.0..2.0f64, -3.0..3.0f64),
        actions in proptest::collection::vec(strategies::action(), 1..60),
    ) {
        let mut robot = FakeRobot::new(Pose2::new(start.0, start.1, start.2)).with_bounds([0.0, 0.0], [3.0, 2.0]);
        for a in &actions {
            prop_assert_eq!(robot.command(*a).unwrap(), *a);
            let p = robot.pose;
            prop_assert!((0.0..=3.0).contains(&p.x) && (0.0..=2.0).contains(&p.y), "{:?}", p);
            prop_assert!(p.yaw.abs() <= std::f64::consts::PI + 1e-12, "{:?}", p);
            let d = robot.observe().unwrap().nearest_obstacle_m.unwrap();
            prop_assert!((0.0..=1.0).contains(&d), "{}", d);
        }
        prop_assert_eq!(&robot.commands, &actions);
    }

    /// Unbounded, a command moves the body by exactly its displacement over `dt_s`, composed
    /// onto the pose.
    #[test]
    fn unbounded_motion_is_plain_kinematics(a in strategies::action(), yaw in -3.0..3.0f64) {
        let mut robot = FakeRobot::new(Pose2::new(0.0, 0.0, yaw));
        robot.command(a).unwrap();
        let [vx, vy, wz] = a.to_velocity(&robot.limits);
        let want = Pose2::new(0.0, 0.0, yaw).compose(&Pose2::new(vx * 0.2, vy * 0.2, wz * 0.2));
        prop_assert!((robot.pose.x - want.x).abs() < 1e-12 && (robot.pose.y - want.y).abs() < 1e-12);
        prop_assert!((robot.pose.yaw - want.yaw).abs() < 1e-12);
    }
}
