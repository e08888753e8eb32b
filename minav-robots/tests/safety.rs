//! The safety layer: the obstacle stop engages before contact from any approach angle, rotation
//! and retreat stay allowed, the watchdog stops a stalled controller in time, NaN never reaches
//! the robot, and dropping the layer stops the robot.

use std::cell::RefCell;
use std::rc::Rc;

use minav_core::testing::check_robot;
use minav_core::{Action, Observation, Pose2, Result, RgbImage, Robot, VelocityLimits};
use minav_robots::safety::{SafetyConfig, SafetyLayer};
use minav_robots::sim::{Layout, SimConfig, SimRobot};
use proptest::prelude::*;

/// A big room: the west wall's face is at x = 1.
const HALL: &str =
    "############\n#..........#\n#..........#\n#..........#\n#..........#\n#..........#\n#..........#\n############\n";

fn hall(start: Pose2) -> SafetyLayer<SimRobot> {
    let sim = SimRobot::with_layout(
        Layout::parse("hall", HALL).unwrap(),
        SimConfig { start: Some(start), ..SimConfig::default() },
    )
    .unwrap();
    SafetyLayer::new(sim, SafetyConfig::default()).unwrap()
}

/// Runs the usual loop (observe, command, wait one action period in physics sub-steps) and
/// returns the smallest clearance seen at any physics step.
fn drive(robot: &mut SafetyLayer<SimRobot>, action: Action, steps: usize) -> f64 {
    let mut min_clear = f64::INFINITY;
    for _ in 0..steps {
        robot.observe().unwrap();
        robot.command(action).unwrap();
        for _ in 0..10 {
            let t = robot.now_s() + 0.02;
            robot.wait_until(t).unwrap();
            let p = robot.inner().true_pose();
            min_clear = min_clear.min(robot.inner().grid().clearance(p.x, p.y));
        }
    }
    min_clear
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
    /// Heading straight at the west wall at any angle within 85 degrees of its normal, at full
    /// speed in the heading direction or any mix of forward and sideways, the robot stops with
    /// its body short of the wall.
    #[test]
    fn the_stop_engages_before_contact_from_any_angle(
        angle_deg in -85.0f64..85.0,
        start_x in 1.8f64..4.0,
        start_y in 3.0f64..5.0,
        sideways in -1.0f32..1.0,
    ) {
        let yaw = std::f64::consts::PI + angle_deg.to_radians();
        let mut robot = hall(Pose2::new(start_x, start_y, yaw));
        let r = robot.inner().config().radius_m;
        // Forward (plus some sideways) in the body frame; the travel bearing stays towards the wall.
        let action = Action::new(1.0, sideways * 0.3, 0.0).unwrap();
        let min_clear = drive(&mut robot, action, 60);
        prop_assert!(min_clear > r + 0.02, "clearance fell to {min_clear:.3} (radius {r})");
        prop_assert!(robot.interventions() > 0 || min_clear > 0.35);
    }
}

#[test]
fn rotation_and_retreat_stay_allowed_near_a_wall() {
    let mut robot = hall(Pose2::new(1.3, 4.0, std::f64::consts::PI)); // 0.3 m from the wall, facing it
    let before = robot.inner().true_pose();
    robot.observe().unwrap();
    let executed = robot.command(Action::new(1.0, 0.0, 1.0).unwrap()).unwrap();
    assert_eq!(executed.to_array(), [0.0, 0.0, 1.0], "translation stopped, rotation kept");
    let t = robot.now_s() + 0.2;
    robot.wait_until(t).unwrap();
    let after = robot.inner().true_pose();
    assert!((after.x - before.x).abs() < 1e-9 && (after.yaw - before.yaw).abs() > 0.05);

    let mut robot = hall(Pose2::new(1.3, 4.0, std::f64::consts::PI));
    robot.observe().unwrap();
    let executed = robot.command(Action::new(-1.0, 0.0, 0.0).unwrap()).unwrap();
    assert_eq!(executed.to_array(), [-1.0, 0.0, 0.0], "retreat is allowed");
    let t = robot.now_s() + 0.4;
    robot.wait_until(t).unwrap();
    assert!(robot.inner().true_pose().x > 1.35, "it moved away from the wall");
}

#[test]
fn the_watchdog_stops_a_stalled_controller_within_the_timeout() {
    let mut robot = hall(Pose2::new(6.0, 4.0, 0.0));
    robot.observe().unwrap();
    robot.command(Action::new(0.8, 0.0, 0.3).unwrap()).unwrap();
    let t0 = robot.now_s();
    // The controller stalls: no command for 5 s.
    robot.wait_until(t0 + 0.5).unwrap();
    assert!(robot.watchdog_fired(), "the watchdog fires at the timeout");
    let at_timeout = robot.inner().true_pose();
    robot.wait_until(t0 + 5.0).unwrap();
    let later = robot.inner().true_pose();
    assert!(
        at_timeout.distance(&later) < 1e-9 && (at_timeout.yaw - later.yaw).abs() < 1e-9,
        "still after the timeout: {at_timeout:?} -> {later:?}"
    );
    // A new command re-arms it.
    robot.command(Action::new(0.5, 0.0, 0.0).unwrap()).unwrap();
    assert!(!robot.watchdog_fired());
}

/// Records every command that reaches it and counts stops.
#[derive(Clone, Default)]
struct Recorder {
    log: Rc<RefCell<(Vec<Action>, u32)>>,
}

impl Robot for Recorder {
    fn observe(&mut self) -> Result<Observation> {
        Ok(Observation::new(0.0, RgbImage::filled(2, 2, [0, 0, 0])?))
    }
    fn command(&mut self, action: Action) -> Result<Action> {
        self.log.borrow_mut().0.push(action);
        Ok(action)
    }
    fn stop(&mut self) -> Result<()> {
        self.log.borrow_mut().1 += 1;
        Ok(())
    }
    fn limits(&self) -> VelocityLimits {
        VelocityLimits::default()
    }
}

proptest! {
    /// Whatever raw components arrive, only valid actions reach the robot; a non-finite one is
    /// an error and stops the robot.
    #[test]
    fn nan_never_reaches_the_robot(commands in proptest::collection::vec(minav_core::testing::strategies::raw_action_components(), 1..40)) {
        let rec = Recorder::default();
        // The recorder reports no ranges: let translation through, to see every component.
        let config = SafetyConfig { drive_without_ranges: true, ..SafetyConfig::default() };
        let mut layer = SafetyLayer::new(rec.clone(), config).unwrap();
        for c in &commands {
            let stops_before = rec.log.borrow().1;
            let result = layer.command_raw(*c);
            if c.iter().all(|v| v.is_finite()) {
                let a = result.unwrap();
                prop_assert!(a.to_array().iter().zip(c).all(|(x, y)| (*x - y.clamp(-1.0, 1.0)).abs() < 1e-7));
            } else {
                prop_assert!(result.is_err());
                prop_assert!(rec.log.borrow().1 > stops_before, "a rejected command stops the robot");
            }
        }
        for a in &rec.log.borrow().0 {
            prop_assert!(a.to_array().iter().all(|v| v.is_finite() && v.abs() <= 1.0));
        }
    }
}

#[test]
fn dropping_the_layer_stops_the_robot() {
    let rec = Recorder::default();
    let layer = SafetyLayer::new(rec.clone(), SafetyConfig::default()).unwrap();
    assert_eq!(rec.log.borrow().1, 0);
    drop(layer);
    assert_eq!(rec.log.borrow().1, 1);
}

#[test]
fn without_a_scan_only_straight_retreat_passes_near_an_obstacle() {
    use minav_robots::safety::safe_action;
    let cfg = SafetyConfig::default();
    let lim = VelocityLimits::default();
    let fwd = Action::new(0.5, 0.2, 0.3).unwrap();
    assert_eq!(safe_action(fwd, None, Some(0.2), &lim, &cfg).to_array(), [0.0, 0.0, 0.3]);
    let back = Action::new(-0.5, 0.0, 0.0).unwrap();
    assert_eq!(safe_action(back, None, Some(0.2), &lim, &cfg), back);
    assert_eq!(safe_action(fwd, None, Some(2.0), &lim, &cfg), fwd);
    assert!(SafetyConfig { stop_distance_m: -1.0, ..cfg }.validate().is_err());
}

/// With no range at all, no translation passes, unless the config says to drive without ranges;
/// a direction no ray of the scan covers counts as blocked.
#[test]
fn without_any_range_or_in_an_unseen_direction_translation_stops() {
    use minav_robots::safety::safe_action;
    let (cfg, lim) = (SafetyConfig::default(), VelocityLimits::default());
    let fwd = Action::new(0.5, 0.2, 0.3).unwrap();
    assert_eq!(safe_action(fwd, None, None, &lim, &cfg).to_array(), [0.0, 0.0, 0.3]);
    let stand = SafetyConfig { drive_without_ranges: true, ..cfg };
    assert_eq!(safe_action(fwd, None, None, &lim, &stand), fwd);
    // Three rays, right, front and left (the Go2's range_info): backwards is unseen.
    let rays = minav_core::Scan {
        angle_min_rad: -std::f32::consts::FRAC_PI_2,
        angle_increment_rad: std::f32::consts::FRAC_PI_2,
        ranges_m: vec![5.0, 5.0, 5.0],
    };
    assert_eq!(safe_action(fwd, Some(&rays), None, &lim, &cfg), fwd);
    let back = Action::new(-0.5, 0.0, 0.0).unwrap();
    assert_eq!(safe_action(back, Some(&rays), None, &lim, &cfg), Action::ZERO);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
    /// The driver's guard, for any sequence of commands and readings (it keeps no state, so this
    /// holds at any command rate): no command with translation towards an obstacle nearer than
    /// the stop distance goes out, no translation goes out on a reading older than the age limit
    /// or on none, and rotation is never changed.
    #[test]
    fn no_guarded_command_closes_on_a_near_obstacle_or_drives_blind(
        steps in proptest::collection::vec(
            (minav_core::testing::strategies::action(), 0.05f32..3.0, 0.0f32..360.0, proptest::option::of(0.0f64..1.0)),
            1..60,
        ),
    ) {
        use minav_robots::safety::CommandGuard;
        let lim = VelocityLimits::default();
        let guard = CommandGuard { config: SafetyConfig::default(), limits: lim, max_range_age_s: 0.25, has_ranges: true };
        for (a, d, wall_deg, age) in steps {
            let scan = wall_scan(d, wall_deg);
            let cmd = a.to_array().map(f64::from);
            let out = guard.check(cmd, age.map(|age| (&scan, age)));
            prop_assert_eq!(out[2], cmd[2], "rotation passes");
            let (vx, vy) = (out[0] * lim.vx_mps, out[1] * lim.vy_mps);
            if vx == 0.0 && vy == 0.0 {
                continue;
            }
            prop_assert!(age.is_some_and(|a| a <= 0.25), "translation on a stale or missing reading: {out:?}");
            let bearing = vy.atan2(vx) as f32;
            let near = scan.nearest_within(bearing, 60f32.to_radians());
            prop_assert!(near >= guard.config.stop_distance_m, "towards an obstacle at {near} m: {cmd:?} -> {out:?}");
        }
    }
}

/// A robot without a range sensor drives only when the config allows it, and then only if the
/// driver says it has none (a range sensor that stopped reporting still stops translation).
#[test]
fn the_guard_drives_without_ranges_only_for_a_robot_that_has_none() {
    use minav_robots::safety::CommandGuard;
    let lim = VelocityLimits::default();
    let stand = SafetyConfig { drive_without_ranges: true, ..SafetyConfig::default() };
    let cmd = [0.5, 0.0, 0.1];
    let none = CommandGuard { config: stand, limits: lim, max_range_age_s: 0.25, has_ranges: false };
    assert_eq!(none.check(cmd, None), cmd);
    assert_eq!(CommandGuard { has_ranges: true, ..none }.check(cmd, None), [0.0, 0.0, 0.1]);
    let strict = CommandGuard { config: SafetyConfig::default(), ..none };
    assert_eq!(strict.check(cmd, None), [0.0, 0.0, 0.1]);
}

/// The stop distance grows with the sensor's distance to the body's edge, the speed, the
/// reaction time and a weaker brake.
#[test]
fn the_stop_distance_covers_the_body_the_reaction_and_the_braking() {
    use minav_robots::safety::stop_distance_for;
    let d = stop_distance_for(0.05, 0.5, 0.27, 1.0, 0.1);
    assert!((f64::from(d) - (0.05 + 0.135 + 0.125 + 0.1)).abs() < 1e-6, "{d}");
    assert!(stop_distance_for(0.3, 0.5, 0.27, 1.0, 0.1) > d);
    assert!(stop_distance_for(0.05, 1.0, 0.27, 1.0, 0.1) > d);
    assert!(stop_distance_for(0.05, 0.5, 0.27, 0.5, 0.1) > d);
}

#[test]
fn the_wrapped_simulator_passes_the_conformance_kit() {
    let mut robot = SafetyLayer::new(SimRobot::new(SimConfig::default()).unwrap(), SafetyConfig::default()).unwrap();
    check_robot(&mut robot, 40).unwrap();
}

/// A scan of 360 rays, one per degree from 0, of a straight wall at `d` metres in the body
/// direction `wall_deg` (rays not hitting it see 10 m).
fn wall_scan(d: f32, wall_deg: f32) -> minav_core::Scan {
    let inc = 1f32.to_radians();
    let normal = wall_deg.to_radians();
    let ranges = (0..360)
        .map(|i| {
            let c = (i as f32 * inc - normal).cos();
            if c > 0.05 { (d / c).min(10.0) } else { 10.0 }
        })
        .collect();
    minav_core::Scan { angle_min_rad: 0.0, angle_increment_rad: inc, ranges_m: ranges }
}

#[test]
fn sliding_steers_along_a_near_wall_and_never_towards_it() {
    use minav_robots::safety::{safe_action, slide_action};
    let lim = VelocityLimits::default();
    let slide = SafetyConfig { slide_distance_m: 0.40, ..SafetyConfig::default() };
    // A wall ahead (the normal at 0 degrees), 0.38 m away: outside the stop distance, inside the
    // slide distance. Forward and a little left is steered left and back, keeping its turn rate.
    let scan = wall_scan(0.38, 0.0);
    let a = Action::new(1.0, 0.3, 0.4).unwrap();
    let s = slide_action(a, Some(&scan), &lim, &slide);
    let [vx, vy, _] = s.to_velocity(&lim);
    assert!(vx < 0.0 && vy > 0.0 && s.wz() == 0.4, "{s:?}");
    // Off, or for a robot that cannot move sideways, nothing changes.
    assert_eq!(slide_action(a, Some(&scan), &lim, &SafetyConfig::default()), a);
    let ackermann = VelocityLimits { vy_mps: 0.0, ..lim };
    assert_eq!(slide_action(a, Some(&scan), &ackermann, &slide), a);
    assert_eq!(slide_action(a, None, &lim, &slide), a);
    // Pointing away from or along the wall, or the wall farther than the slide distance: unchanged.
    for b in [Action::new(-1.0, 0.2, 0.0).unwrap(), Action::new(0.0, 1.0, 0.0).unwrap()] {
        assert_eq!(slide_action(b, Some(&scan), &lim, &slide), b);
    }
    assert_eq!(slide_action(a, Some(&wall_scan(0.5, 0.0)), &lim, &slide), a);
    assert!(SafetyConfig { slide_distance_m: f32::NAN, ..slide }.validate().is_err());
    assert!(SafetyConfig { slide_distance_m: -0.1, ..slide }.validate().is_err());
    // Inside the stop distance a slid command is let through (it leaves the wall), where the
    // plain stop zeroes the translation.
    let close = wall_scan(0.30, 0.0);
    let plain = safe_action(a, Some(&close), None, &lim, &SafetyConfig::default());
    assert_eq!((plain.vx(), plain.vy()), (0.0, 0.0));
    let slid = safe_action(a, Some(&close), None, &lim, &slide);
    assert!(slid.vy() != 0.0 && slid.to_velocity(&lim)[0] < 0.0, "{slid:?}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]
    /// With sliding on, any command near a wall at any bearing and distance comes out either
    /// moving away from the wall's nearest point or with no translation at all.
    #[test]
    fn a_slid_command_never_closes_on_the_nearest_wall(
        d in 0.21f32..0.6,
        wall_deg in 0.0f32..360.0,
        a in minav_core::testing::strategies::action(),
    ) {
        use minav_robots::safety::safe_action;
        let lim = VelocityLimits::default();
        let slide = SafetyConfig { slide_distance_m: 0.40, ..SafetyConfig::default() };
        let scan = wall_scan(d, wall_deg);
        let out = safe_action(a, Some(&scan), None, &lim, &slide);
        let [vx, vy, _] = out.to_velocity(&lim);
        let n = wall_deg.to_radians();
        let toward = vx * f64::from(n.cos()) + vy * f64::from(n.sin());
        if d < slide.slide_distance_m {
            // Never within the sector at the wall's nearest point (60 degrees), as the layer sees
            // that point: at the scan's nearest ray, up to half an increment (0.5 degrees) from
            // the wall's true normal, so the bound is cos(59.5 degrees).
            let half_ray = f64::from(scan.angle_increment_rad) / 2.0;
            let sector = (60f64.to_radians() - half_ray).cos();
            prop_assert!(toward <= sector * vx.hypot(vy) + 1e-6, "closing at {toward} from {a:?} to {out:?}");
        }
        if d < slide.stop_distance_m {
            // The plain stop's guarantee holds for the slid command too.
            let bearing = vy.atan2(vx) as f32;
            let blocked = scan.nearest_within(bearing, 60f32.to_radians()) < slide.stop_distance_m;
            prop_assert!(!blocked || (vx == 0.0 && vy == 0.0), "{a:?} -> {out:?}");
        }
    }
}

#[test]
fn a_sliding_layer_carries_the_robot_along_a_wall_it_drives_at() {
    // Facing the west wall from 0.6 m, commanded forward and a little left (north-west) for 6 s.
    let start = Pose2::new(1.6, 4.0, std::f64::consts::PI);
    let run = |config: SafetyConfig| {
        let sim = SimRobot::with_layout(
            Layout::parse("hall", HALL).unwrap(),
            SimConfig { start: Some(start), ..SimConfig::default() },
        )
        .unwrap();
        let mut robot = SafetyLayer::new(sim, config).unwrap();
        let min_clear = drive(&mut robot, Action::new(1.0, -0.2, 0.0).unwrap(), 30);
        (robot.inner().true_pose(), min_clear, robot.inner().config().radius_m)
    };
    let (stopped, _, _) = run(SafetyConfig::default());
    let (slid, clear, r) = run(SafetyConfig { slide_distance_m: 0.40, ..SafetyConfig::default() });
    assert!(clear > r + 0.02, "clearance fell to {clear:.3}");
    // The slide keeps the command's part along the wall (0.2 of the sideways limit, for 6 s),
    // where the plain stop holds the robot at the wall.
    let (moved_stopped, moved_slid) = ((stopped.y - start.y).abs(), (slid.y - start.y).abs());
    let along = 0.2 * VelocityLimits::default().vy_mps * 6.0;
    assert!(
        moved_slid > 0.8 * along && moved_stopped < 0.2 * along,
        "along the wall: {moved_slid:.2} m slid, {moved_stopped:.2} m stopped, {along:.2} m commanded"
    );
}
