//! The collect and navigate loops against small fakes: arrival, step limits, early stop, and
//! the robot stopped on every exit path, errors included.

use std::ops::ControlFlow;
use std::path::Path;

use minav_core::loops::{
    Approach, CollectConfig, Finish, NavigateConfig, Peak, Recovery, Retrace, ReturnToBest, TurnToMatch, Unstick,
    collect, encode_goal, navigate, navigate_until, towards,
};
use minav_core::recording::{RecordingMeta, RecordingReader, RecordingWriter};
use minav_core::testing::FakeRobot;
use minav_core::{
    Action, ArrivalTest, Batch, DatasetIndex, Encoder, Error, GoalRole, GoalSampler, Metrics, NoiseProcess,
    OfflineAgent, Pose2, Result, RewardConfig, RgbImage, Robot, VelocityLimits,
};
use ndarray::Array2;
use rand::{Rng, SeedableRng};

/// A robot on a line: the frame's red channel is its position (0..=255), commands move it by
/// `vx * 2` per step (10 units/s at 5 Hz, its reported top speed; it cannot strafe).
fn line_robot(x: f64) -> FakeRobot {
    FakeRobot::new(Pose2::new(x, 0.0, 0.0))
        .with_limits(VelocityLimits { vx_mps: 10.0, vy_mps: 0.0, wz_radps: 1.0 })
        .with_view(|p| RgbImage::filled(4, 4, [p.x.round().clamp(0.0, 255.0) as u8, 0, 0]))
}

/// Embeds position x (the red channel) on a circle: cos similarity falls off with distance.
struct AngleEncoder {
    dim: usize,
}

impl Encoder for AngleEncoder {
    fn dim(&self) -> usize {
        self.dim
    }
    fn identity(&self) -> String {
        "angle".into()
    }
    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        Ok(Array2::from_shape_fn((images.len(), self.dim), |(i, j)| {
            let x = f32::from(images[i].pixel(0, 0)[0]) * 0.15;
            if j == 0 { x.cos() } else { x.sin() }
        }))
    }
}

/// Always drives with a fixed forward command.
struct Constant(f32);

impl OfflineAgent for Constant {
    fn update(&mut self, _batch: &Batch, _rng: &mut dyn Rng) -> Result<Metrics> {
        Ok(Metrics::new())
    }
    fn act(&self, _state: &[f32], _goal: &[f32]) -> Result<Action> {
        Action::new(self.0, 0.0, 0.0)
    }
    fn save(&self, _dir: &Path) -> Result<()> {
        Ok(())
    }
    fn load(&mut self, _dir: &Path) -> Result<()> {
        Ok(())
    }
    fn steps(&self) -> u64 {
        0
    }
}

/// A noise of a given dimension that always says 0.5 forward.
struct Forward(usize);

impl NoiseProcess for Forward {
    fn dims(&self) -> usize {
        self.0
    }
    fn sample(&mut self, _rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
        out.fill(0.0);
        out[0] = 0.5;
        Ok(())
    }
}

/// Goals are always the transition itself.
struct SelfGoal;

impl GoalSampler for SelfGoal {
    fn sample_goal(&self, index: usize, _role: GoalRole, _data: &DatasetIndex, _rng: &mut dyn Rng) -> Result<usize> {
        Ok(index)
    }
}

#[test]
fn every_trait_is_object_safe_and_boxes() {
    let _e: Box<dyn Encoder> = Box::new(AngleEncoder { dim: 2 });
    let _n: Box<dyn NoiseProcess> = Box::new(Forward(3));
    let _g: Box<dyn GoalSampler> = Box::new(SelfGoal);
    let _a: Box<dyn OfflineAgent> = Box::new(Constant(1.0));
    let _r: Box<dyn Robot> = Box::new(line_robot(0.0));
    // Blanket impls: a &mut of a boxed trait object is itself an implementation.
    let mut boxed: Box<dyn Robot> = Box::new(line_robot(0.0));
    fn takes_robot(r: &mut dyn Robot) -> VelocityLimits {
        r.limits()
    }
    let mut by_ref = &mut boxed;
    assert_eq!(takes_robot(&mut by_ref), line_robot(0.0).limits());
}

#[test]
fn navigate_declares_arrival_at_the_goal() {
    let mut robot = line_robot(0.0);
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [20, 0, 0]).unwrap()).unwrap();
    let out = navigate(&mut robot, &mut encoder, &Constant(1.0), &goal, &NavigateConfig::default()).unwrap();
    assert!(out.declared_arrival, "{out:?}");
    // Moving 2 per step from 0, the agent arrives near x = 20 (cos falls off by 0.15 rad per unit).
    let x = out.path.last().unwrap().x;
    assert!((14.0..=24.0).contains(&x), "{out:?}");
    assert!((7..=12).contains(&out.steps), "{out:?}");
    assert!(out.final_similarity >= 0.8);
    assert_eq!(out.path.len() as u32, out.steps + 1, "one pose per observation");
    assert!((out.time_s - f64::from(out.steps) / 5.0).abs() < 1e-12);
    assert_eq!(robot.stops, 1, "the robot is stopped when navigation ends");
}

#[test]
fn navigate_gives_up_at_the_step_limit() {
    // Half a period (about 21 units at 0.15 rad per unit) from the goal, standing still.
    let mut robot = line_robot(41.0);
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [20, 0, 0]).unwrap()).unwrap();
    let cfg = NavigateConfig { max_steps: 25, ..NavigateConfig::default() };
    let out = navigate(&mut robot, &mut encoder, &Constant(0.0), &goal, &cfg).unwrap();
    assert!(!out.declared_arrival);
    assert_eq!(out.steps, 25);
    assert_eq!(robot.stops, 1);
}

/// Arrives once the newest frame's first component (cos of the position angle) is at most
/// `below`, whatever the goal; fails at observation `fail_at` if set.
struct ArriveBelow {
    below: f32,
    fail: bool,
}

impl ArrivalTest for ArriveBelow {
    fn arrived(&self, state: &[f32], goal: &[f32]) -> Result<bool> {
        if self.fail {
            return Err(Error::plugin("the arrival test", "its model is gone"));
        }
        Ok(state[state.len() - goal.len()] <= self.below)
    }
    fn describe(&self) -> String {
        format!("cos <= {}", self.below)
    }
}

#[test]
fn navigate_until_asks_the_given_arrival_test() {
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [20, 0, 0]).unwrap()).unwrap();
    // The similarity test would stop near x = 20; this one waits until cos(0.15 x) <= 0, past
    // x = 10.5 (the agent moves 2 per step from 0: six steps, at x = 12).
    let mut robot = line_robot(0.0);
    let test = ArriveBelow { below: 0.0, fail: false };
    let out =
        navigate_until(&mut robot, &mut encoder, &Constant(1.0), &goal, &test, &NavigateConfig::default()).unwrap();
    assert!(out.declared_arrival, "{out:?}");
    assert_eq!(out.steps, 6, "{out:?}");
    assert!((out.path.last().unwrap().x - 12.0).abs() < 1e-9, "{out:?}");
    assert_eq!(robot.stops, 1);
    // One that never arrives runs to the step limit, and the default test is the similarity's.
    let mut robot = line_robot(0.0);
    let never = ArriveBelow { below: -2.0, fail: false };
    let cfg = NavigateConfig { max_steps: 9, ..NavigateConfig::default() };
    let out = navigate_until(&mut robot, &mut encoder, &Constant(1.0), &goal, &never, &cfg).unwrap();
    assert!(!out.declared_arrival && out.steps == 9, "{out:?}");
    let mut a = line_robot(0.0);
    let mut b = line_robot(0.0);
    let similarity = minav_core::SimilarityArrival { delta_done: 0.8 };
    let by_default = navigate(&mut a, &mut encoder, &Constant(1.0), &goal, &NavigateConfig::default()).unwrap();
    let explicit =
        navigate_until(&mut b, &mut encoder, &Constant(1.0), &goal, &similarity, &NavigateConfig::default()).unwrap();
    assert_eq!(by_default, explicit);
    // A failing test ends the episode with its error, and the robot stopped.
    let mut robot = line_robot(0.0);
    let broken = ArriveBelow { below: 0.0, fail: true };
    let err = navigate_until(&mut robot, &mut encoder, &Constant(1.0), &goal, &broken, &NavigateConfig::default())
        .unwrap_err();
    assert!(err.to_string().contains("arrival test"), "{err}");
    assert_eq!(robot.stops, 1);
}

#[test]
fn peak_arrival_waits_for_the_views_best_match() {
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [21, 0, 0]).unwrap()).unwrap();
    let mut drive = |cfg: &NavigateConfig| {
        let mut robot = line_robot(0.0);
        let out = navigate(&mut robot, &mut encoder, &Constant(1.0), &goal, cfg).unwrap();
        assert_eq!(robot.stops, 1);
        out
    };
    // The goal at x = 21, and a lenient threshold that the view passes well short of it (x = 18).
    let base = NavigateConfig { reward: RewardConfig { delta_done: 0.55 }, ..NavigateConfig::default() };
    let plain = drive(&base);
    let peak = drive(&NavigateConfig { peak: Some(Peak::default()), ..base });
    // Moving 2 per step, the mean cosine of the four stacked frames is highest with them at
    // 18..=24, around the goal, and falls at the next step: arrival is declared there, at 26.
    assert!(plain.declared_arrival && peak.declared_arrival, "{plain:?} {peak:?}");
    assert!((plain.path.last().unwrap().x - 18.0).abs() < 1e-9, "{plain:?}");
    assert!((peak.path.last().unwrap().x - 26.0).abs() < 1e-9, "{peak:?}");
    assert!(peak.steps > plain.steps);
    assert_eq!(peak.path[..plain.path.len()], plain.path[..], "the same drive until the test accepts");
    // The similarity rose at every step from the plain stop to the peak.
    let sim = |x: f64| -> f32 {
        let c = |x: f64| (0.15 * (x - 21.0)).cos() as f32;
        (c(x) + c(x - 2.0) + c(x - 4.0) + c(x - 6.0)) / 4.0
    };
    let xs: Vec<f64> = peak.path[plain.path.len() - 1..].iter().map(|p| p.x).collect();
    for w in xs.windows(2).take(xs.len() - 2) {
        assert!(sim(w[1]) > sim(w[0]), "{xs:?}");
    }
    assert!(sim(26.0) < sim(24.0) && (peak.final_similarity - sim(26.0)).abs() < 1e-5, "{peak:?}");
    // No rising actions is the plain test; a limit of one stops one action after it accepts.
    assert_eq!(drive(&NavigateConfig { peak: Some(Peak { max_steps: 0 }), ..base }), plain);
    let one = drive(&NavigateConfig { peak: Some(Peak { max_steps: 1 }), ..base });
    assert!(one.declared_arrival && one.steps == plain.steps + 1, "{one:?}");
    // The step limit falling while the view still rises counts as arrived: the test accepted.
    let cut = NavigateConfig { max_steps: plain.steps + 1, peak: Some(Peak::default()), ..base };
    let cut = drive(&cut);
    assert!(cut.declared_arrival && cut.steps == plain.steps + 1, "{cut:?}");
    // From TOML's shape (serde), and left out when unset.
    let parsed: NavigateConfig = serde_json::from_str(r#"{"peak": {}}"#).unwrap();
    assert_eq!(parsed.peak, Some(Peak::default()));
    assert!(!serde_json::to_string(&NavigateConfig::default()).unwrap().contains("peak"));
}

#[test]
fn the_return_goes_back_to_the_best_view_it_passed() {
    let mut encoder = AngleEncoder { dim: 2 };
    let at = |x: f32| vec![(0.15 * x).cos(), (0.15 * x).sin()];
    let drive = |encoder: &mut AngleEncoder, goal: &[f32], cfg: &NavigateConfig, blind: bool| {
        let mut robot = line_robot(1.0);
        robot.blind = blind;
        let out = navigate(&mut robot, encoder, &Constant(1.0), goal, cfg).unwrap();
        assert_eq!(robot.stops, 1);
        (out, robot.pose.x)
    };
    // Driving 2 per step from x = 1, the robot sees the goal's own view at x = 21, but its four
    // stacked frames never all match it: a strict test never accepts.
    let base = NavigateConfig { max_steps: 40, reward: RewardConfig { delta_done: 0.95 }, ..NavigateConfig::default() };
    let (plain, _) = drive(&mut encoder, &at(21.0), &base, false);
    assert!(!plain.declared_arrival && plain.steps == 40, "{plain:?}");
    // With the return, it notices the view falling off (x = 25: cosine 0.83 < 1 - 0.15), drives
    // back to x = 21 on odometry and stands there until the stack is that view.
    let back = NavigateConfig { return_to_best: Some(ReturnToBest::default()), ..base };
    let (out, x) = drive(&mut encoder, &at(21.0), &back, false);
    assert!(out.declared_arrival && (x - 21.0).abs() < 0.5 && out.final_similarity >= 0.95, "{out:?}");
    let xs: Vec<f64> = out.path.iter().map(|p| p.x).collect();
    let turn = xs.windows(2).position(|w| w[1] < w[0]).unwrap();
    assert_eq!(xs[turn], 25.0, "{xs:?}");
    assert_eq!(out.path[..=turn], plain.path[..=turn], "the agent's drive until the view fell");
    assert!(xs[turn..].windows(2).all(|w| w[1] <= w[0] && w[1] >= 21.0 - 1e-9), "straight back, no overshoot: {xs:?}");
    // Without a pose there is nothing to go back to: the plain drive.
    let (blind, _) = drive(&mut encoder, &at(21.0), &back, true);
    assert_eq!((blind.declared_arrival, blind.steps), (false, 40));
    // A best view that does not pass the test is returned to once: the agent drives on past it
    // again and the robot does not come back for the same view.
    // (The encoder's circle repeats every 42 units: 36 steps stay short of the goal's alias.)
    let strict = NavigateConfig { max_steps: 36, reward: RewardConfig { delta_done: 0.999 }, ..back };
    let (once, _) = drive(&mut encoder, &at(21.5), &strict, false);
    let xs: Vec<f64> = once.path.iter().map(|p| p.x).collect();
    let reversals = xs.windows(3).filter(|w| w[1] > w[0] && w[2] < w[1]).count();
    assert!(!once.declared_arrival && once.steps == 36 && reversals == 1, "{xs:?}");
    assert!(*xs.last().unwrap() > 27.5, "driving on after the return: {xs:?}");
    // A pose that is not finite is an error naming it, and the robot is stopped.
    let mut lost = line_robot(f64::NAN);
    let err = navigate(&mut lost, &mut encoder, &Constant(1.0), &at(21.0), &back).unwrap_err();
    assert!(matches!(err, Error::NonFinite { .. }) && err.to_string().contains("pose"), "{err}");
    assert_eq!(lost.stops, 1);
    // Bad fields are named; TOML's shape parses; unset stays out of the JSON.
    for (bad, field) in [
        (ReturnToBest { near: f32::NAN, ..ReturnToBest::default() }, "near"),
        (ReturnToBest { drop: 0.0, ..ReturnToBest::default() }, "drop"),
        (ReturnToBest { tolerance_m: -1.0, ..ReturnToBest::default() }, "tolerance_m"),
        (ReturnToBest { max_steps: 0, ..ReturnToBest::default() }, "max_steps"),
    ] {
        let err = NavigateConfig { return_to_best: Some(bad), ..base }.validate().unwrap_err();
        assert!(err.to_string().contains(field), "{err}");
    }
    let parsed: NavigateConfig = serde_json::from_str(r#"{"return_to_best": {"near": 0.7}}"#).unwrap();
    assert_eq!(parsed.return_to_best, Some(ReturnToBest { near: 0.7, ..ReturnToBest::default() }));
    assert!(!serde_json::to_string(&NavigateConfig::default()).unwrap().contains("return"));
}

#[test]
fn navigate_errors_stop_the_robot() {
    let mut robot = line_robot(0.0);
    robot.silent_after = Some(3);
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [20, 0, 0]).unwrap()).unwrap();
    let err = navigate(&mut robot, &mut encoder, &Constant(-1.0), &goal, &NavigateConfig::default()).unwrap_err();
    assert!(err.to_string().contains("silent"), "{err}");
    assert_eq!(robot.stops, 1);
    // A goal of the wrong size is rejected before the robot moves.
    let mut robot = line_robot(0.0);
    let err =
        navigate(&mut robot, &mut encoder, &Constant(1.0), &[1.0, 0.0, 0.0], &NavigateConfig::default()).unwrap_err();
    assert!(matches!(err, Error::Shape { .. }), "{err}");
    let err =
        navigate(&mut robot, &mut encoder, &Constant(1.0), &[f32::NAN, 0.0], &NavigateConfig::default()).unwrap_err();
    assert!(matches!(err, Error::NonFinite { .. }), "{err}");
    assert_eq!(robot.pose.x, 0.0);
}

fn new_writer(dir: &Path) -> RecordingWriter {
    RecordingWriter::create(dir, &RecordingMeta::new("line", "forward", 5.0, VelocityLimits::default())).unwrap()
}

#[test]
fn collect_records_every_step_with_episode_ends() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = new_writer(dir.path());
    let mut robot = line_robot(0.0);
    let cfg = CollectConfig { total_steps: 23, steps_per_episode: 10, ..CollectConfig::default() };
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
    let s = collect(&mut robot, &mut Forward(3), &mut w, &cfg, &mut rng, &mut |_| ControlFlow::Continue(())).unwrap();
    assert_eq!((s.steps, s.episodes, s.stopped_early), (23, 3, false));
    assert_eq!(robot.stops, 1);
    let (records, _) = RecordingReader::open(dir.path()).unwrap().read_all().unwrap();
    assert_eq!(records.len(), 23);
    let ends: Vec<usize> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| r.end != minav_core::recording::EpisodeEnd::Continues)
        .map(|(i, _)| i)
        .collect();
    assert_eq!(ends, vec![9, 19, 22]);
    assert_eq!(records[12].episode, 1);
    assert_eq!(records[12].step, 2);
    assert_eq!(records[5].commanded.vx(), 0.5);
    assert!((records[22].timestamp_s - 22.0 * 0.2).abs() < 1e-9);
    // The frame seen at step t is the one before the t-th command moved the robot.
    assert_eq!(records[3].pose.unwrap().x, 3.0);
    assert!(
        records[3].frame.decode().unwrap().pixel(0, 0)[0].abs_diff(3) <= 2,
        "JPEG keeps a flat frame within 2 levels"
    );
}

#[test]
fn collect_stops_early_and_on_errors_keeping_what_was_written() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = new_writer(dir.path());
    let mut robot = line_robot(0.0);
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(0);
    let cfg = CollectConfig { total_steps: 100, ..CollectConfig::default() };
    let s = collect(&mut robot, &mut Forward(3), &mut w, &cfg, &mut rng, &mut |p| {
        if p.done == 5 { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    })
    .unwrap();
    assert!(s.stopped_early);
    assert_eq!(s.steps, 5);
    assert_eq!(robot.stops, 1);
    drop(w);

    let dir = tempfile::tempdir().unwrap();
    let mut w = new_writer(dir.path());
    let mut robot = line_robot(0.0);
    robot.silent_after = Some(7);
    let err =
        collect(&mut robot, &mut Forward(3), &mut w, &cfg, &mut rng, &mut |_| ControlFlow::Continue(())).unwrap_err();
    assert!(matches!(err, Error::Robot(_)));
    assert_eq!(robot.stops, 1, "the robot is stopped when the loop fails");
    drop(w);
    assert_eq!(RecordingReader::open(dir.path()).unwrap().read_all().unwrap().0.len(), 7, "what was written is kept");

    let dir = tempfile::tempdir().unwrap();
    let mut w = new_writer(dir.path());
    let err =
        collect(&mut line_robot(0.0), &mut Forward(2), &mut w, &cfg, &mut rng, &mut |_| ControlFlow::Continue(()))
            .unwrap_err();
    assert!(matches!(err, Error::Shape { .. }), "{err}");
    let bad = CollectConfig { action_rate_hz: 0.0, ..cfg };
    let err =
        collect(&mut line_robot(0.0), &mut Forward(3), &mut w, &bad, &mut rng, &mut |_| ControlFlow::Continue(()))
            .unwrap_err();
    assert!(err.to_string().contains("action_rate_hz"), "{err}");
}

/// A robot that sees only its heading: the frame's red channel is `100 + yaw / 2 degrees` (the
/// goal's view is red 100, yaw 0), or `fixed` whatever the yaw; `wz` turns it at 1 rad/s for
/// 0.2 s per command.
fn turn_robot(yaw_deg: f64, fixed: Option<u8>) -> FakeRobot {
    FakeRobot::new(Pose2::new(0.0, 0.0, yaw_deg.to_radians())).with_view(move |p| {
        let red = fixed.unwrap_or((100.0 + p.yaw.to_degrees() / 2.0).round().clamp(0.0, 255.0) as u8);
        RgbImage::filled(4, 4, [red, 0, 0])
    })
}

/// How many of the robot's commands asked it to translate.
fn translating(robot: &FakeRobot) -> usize {
    robot.commands.iter().filter(|a| a.vx() != 0.0 || a.vy() != 0.0).count()
}

/// At the goal's place, 8 degrees off its heading (cosine 0.83: near, not arrived), an agent
/// that only creeps forward never arrives; with the finish it turns in place onto the view,
/// whichever way it first turns, and never translates meanwhile. An agent driving fast is left
/// alone.
#[test]
fn turn_to_match_finds_the_goals_heading() {
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [100, 0, 0]).unwrap()).unwrap();
    let strict = RewardConfig { delta_done: 0.9 };
    let plain = NavigateConfig { max_steps: 60, reward: strict, ..NavigateConfig::default() };
    let finishing = NavigateConfig { turn_to_match: Some(TurnToMatch::default()), ..plain };
    let creeping = Constant(0.2);
    let mut robot = turn_robot(-8.0, None);
    let out = navigate(&mut robot, &mut encoder, &creeping, &goal, &plain).unwrap();
    assert!(!out.declared_arrival, "without the finish the view is never matched: {out:?}");
    let mut robot = turn_robot(-8.0, None);
    let out = navigate(&mut robot, &mut encoder, &Constant(1.0), &goal, &finishing).unwrap();
    assert!(!out.declared_arrival && translating(&robot) == 60, "a fast agent drives on: {out:?}");
    let mut steps = Vec::new();
    for start in [-8.0, 8.0] {
        // The agent's wz is 0, so the first turn is to positive yaw: right from -8, wrong from 8.
        let mut robot = turn_robot(start, None);
        let out = navigate(&mut robot, &mut encoder, &creeping, &goal, &finishing).unwrap();
        assert!(out.declared_arrival && out.final_similarity >= 0.9, "from {start} degrees: {out:?}");
        let yaw_deg = robot.pose.yaw.to_degrees();
        assert!(yaw_deg.abs() < 6.0, "from {start}: ends at {yaw_deg} degrees");
        assert_eq!(translating(&robot), 0, "from {start}: a turn in place");
        steps.push(out.steps);
    }
    assert!(steps[0] < steps[1], "the wrong way first costs steps: {steps:?}");
}

/// A view that looks near the goal's whatever the heading (cosine 0.83 everywhere) holds the
/// robot for `max_steps` turning steps, then the agent drives again and the turn does not
/// restart while the view stays near.
#[test]
fn turn_to_match_gives_up_on_a_view_that_only_looks_near() {
    let mut encoder = AngleEncoder { dim: 2 };
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [100, 0, 0]).unwrap()).unwrap();
    let turn = TurnToMatch { max_steps: 10, ..TurnToMatch::default() };
    let strict = RewardConfig { delta_done: 0.9 };
    let cfg = NavigateConfig { max_steps: 40, reward: strict, turn_to_match: Some(turn), ..NavigateConfig::default() };
    let mut robot = turn_robot(0.0, Some(104));
    let out = navigate(&mut robot, &mut encoder, &Constant(0.2), &goal, &cfg).unwrap();
    assert!(!out.declared_arrival && out.steps == 40, "{out:?}");
    assert!(robot.commands[..10].iter().all(|a| a.vx() == 0.0 && a.wz() != 0.0), "{:?}", robot.commands);
    assert!(robot.commands[10..].iter().all(|a| *a == Action::new(0.2, 0.0, 0.0).unwrap()), "{:?}", robot.commands);
    let bad = NavigateConfig { turn_to_match: Some(TurnToMatch { min_yaw_rate: 0.5, ..turn }), ..cfg };
    let err = navigate(&mut robot, &mut encoder, &Constant(0.2), &goal, &bad).unwrap_err().to_string();
    assert!(err.contains("turn_to_match.min_yaw_rate"), "{err}");
    let parsed: NavigateConfig = serde_json::from_str(r#"{"turn_to_match": {"near": 0.7}}"#).unwrap();
    assert_eq!(parsed.turn_to_match, Some(TurnToMatch { near: 0.7, ..TurnToMatch::default() }));
}

/// A unicycle in a box (`x <= x_max`, `y <= y_max`): what would leave it is held at the wall,
/// as a safety layer holds a robot. Its frame's red channel is `100 + 10 y` (so views tell only
/// how far it has come along y).
fn box_robot(x_max: f64, y_max: f64) -> FakeRobot {
    FakeRobot::new(Pose2::new(1.0, 0.0, 0.0))
        .with_limits(VelocityLimits { vx_mps: 0.5, vy_mps: 0.0, wz_radps: 1.0 })
        .with_bounds([f64::NEG_INFINITY; 2], [x_max, y_max])
        .with_view(|p| RgbImage::filled(4, 4, [(100.0 + 10.0 * p.y).round().clamp(0.0, 255.0) as u8, 0, 0]))
}

/// An agent that always drives straight ahead, facing a wall with its goal 2 m to its left,
/// never gets there; with the recovery, once it has stood still for the window it backs off,
/// turns left, and drives on to the goal. Recoveries alternate their way; a robot without a
/// pose is left to the agent.
#[test]
fn unstick_backs_off_and_turns_a_robot_held_at_a_wall() {
    let mut encoder = AngleEncoder { dim: 2 };
    // The view 2 m along y.
    let goal = encode_goal(&mut encoder, &RgbImage::filled(4, 4, [120, 0, 0]).unwrap()).unwrap();
    let plain =
        NavigateConfig { max_steps: 150, reward: RewardConfig { delta_done: 0.9 }, ..NavigateConfig::default() };
    let unstick = Unstick::default();
    let recovering = NavigateConfig { unstick: Some(unstick), ..plain };
    let agent = Constant(0.5);
    let mut robot = box_robot(2.0, f64::INFINITY);
    let out = navigate(&mut robot, &mut encoder, &agent, &goal, &plain).unwrap();
    assert!(!out.declared_arrival && out.steps == 150, "{out:?}");
    assert!((robot.pose.x - 2.0).abs() < 1e-9 && robot.pose.y == 0.0, "held at the wall: {:?}", robot.pose);

    let mut robot = box_robot(2.0, f64::INFINITY);
    let out = navigate(&mut robot, &mut encoder, &agent, &goal, &recovering).unwrap();
    assert!(out.declared_arrival && (robot.pose.y - 2.0).abs() < 0.2, "{out:?} at {:?}", robot.pose);
    // 0.05 m a step from x = 1: at the wall after 20 actions, then still for the window.
    let forward = Action::new(0.5, 0.0, 0.0).unwrap();
    let first = robot.commands.iter().position(|a| *a != forward).unwrap();
    assert_eq!(first, 20 + unstick.window as usize - 1, "{:?}", robot.commands);
    let back = Action::new(-unstick.reverse, 0.0, 0.0).unwrap();
    let left = Action::new(0.0, 0.0, unstick.yaw_rate).unwrap();
    let n = (unstick.back_steps + unstick.turn_steps) as usize;
    let expected: Vec<Action> = (0..n).map(|i| if i < unstick.back_steps as usize { back } else { left }).collect();
    assert_eq!(robot.commands[first..first + n], expected[..]);
    assert!(robot.commands[first + n..].iter().all(|a| *a == forward), "the agent again after one recovery");

    // Boxed in on two sides, it recovers again and again, turning left, right, left...
    let mut robot = box_robot(2.0, 1.0);
    let out =
        navigate(&mut robot, &mut encoder, &agent, &goal, &NavigateConfig { max_steps: 300, ..recovering }).unwrap();
    assert!(!out.declared_arrival);
    let turns: Vec<f32> = robot.commands.iter().filter(|a| a.wz() != 0.0).map(|a| a.wz()).collect();
    let ways: Vec<f32> = turns.chunks(unstick.turn_steps as usize).map(|c| c[0]).collect();
    assert!(ways.len() >= 3, "{ways:?}");
    for (i, w) in ways.iter().enumerate() {
        assert_eq!(*w, if i % 2 == 0 { 1.0 } else { -1.0 }, "{ways:?}");
    }

    // Without a pose, the agent's drive.
    let mut robot = box_robot(2.0, f64::INFINITY);
    robot.blind = true;
    let out = navigate(&mut robot, &mut encoder, &agent, &goal, &recovering).unwrap();
    assert!(!out.declared_arrival && robot.commands.iter().all(|a| *a == forward));
    // A pose that is not finite is an error naming it.
    let mut robot = box_robot(2.0, f64::INFINITY);
    robot.pose = Pose2::new(f64::NAN, 0.0, 0.0);
    let err = navigate(&mut robot, &mut encoder, &agent, &goal, &recovering).unwrap_err();
    assert!(matches!(err, Error::NonFinite { .. }) && err.to_string().contains("pose"), "{err}");
    // Bad fields are named; TOML's shape parses; unset stays out of the JSON.
    for (bad, field) in [
        (Unstick { window: 0, ..unstick }, "window"),
        (Unstick { still_m: 0.0, ..unstick }, "still_m"),
        (Unstick { still_rad: f64::NAN, ..unstick }, "still_rad"),
        (Unstick { reverse: 1.5, ..unstick }, "reverse"),
        (Unstick { yaw_rate: 0.0, ..unstick }, "yaw_rate"),
        (Unstick { back_steps: 0, turn_steps: 0, ..unstick }, "turn_steps"),
    ] {
        let err = NavigateConfig { unstick: Some(bad), ..plain }.validate().unwrap_err();
        assert!(err.to_string().contains(field), "{err}");
    }
    // Used without validating, a non-finite command is an error, not a panic.
    let turning = Recovery::Recovering { step: unstick.back_steps, done: 0 };
    let err = Unstick { yaw_rate: f32::NAN, ..unstick }.command(&turning).unwrap_err();
    assert!(matches!(err, Error::InvalidAction { .. }), "{err}");
    let parsed: NavigateConfig = serde_json::from_str(r#"{"unstick": {"window": 5}}"#).unwrap();
    assert_eq!(parsed.unstick, Some(Unstick { window: 5, ..unstick }));
    assert!(!serde_json::to_string(&NavigateConfig::default()).unwrap().contains("unstick"));
}

proptest::proptest! {
    /// Over any path: the recovery starts only once the robot has stayed within `still_m` and
    /// `still_rad` of one pose for `window` observations, lasts `back_steps + turn_steps`
    /// actions, and never starts while the robot keeps moving.
    #[test]
    fn unstick_acts_only_on_a_robot_that_stood_still(
        moves in proptest::collection::vec((0.0f64..0.2, -0.3f64..0.3), 1..200),
        window in 1u32..15,
    ) {
        let unstick = Unstick { window, ..Unstick::default() };
        let n = unstick.back_steps + unstick.turn_steps;
        let mut phase = Recovery::START;
        let mut pose = Pose2::new(0.0, 0.0, 0.0);
        let mut poses: Vec<Pose2> = Vec::new();
        let mut recovering = 0u32;
        for (step, turn) in moves {
            let before = phase;
            phase = unstick.next(phase, pose);
            poses.push(pose);
            match (before, phase) {
                (Recovery::Watching { .. }, Recovery::Recovering { step: 0, .. }) => {
                    // Every pose since the anchor is within bounds of it, for `window` observations.
                    let Recovery::Watching { anchor: Some(anchor), still, .. } = before else {
                        panic!("started without an anchor: {before:?}")
                    };
                    proptest::prop_assert_eq!(still + 1, window);
                    let last = &poses[poses.len() - 1 - window as usize..];
                    proptest::prop_assert_eq!(last[0], anchor);
                    for p in last {
                        let rel = anchor.inverse().compose(p);
                        proptest::prop_assert!(rel.x.hypot(rel.y) <= unstick.still_m && rel.yaw.abs() <= unstick.still_rad);
                    }
                    recovering = 1;
                }
                (Recovery::Recovering { .. }, Recovery::Recovering { .. }) => recovering += 1,
                (Recovery::Recovering { .. }, Recovery::Watching { .. }) => {
                    proptest::prop_assert_eq!(recovering, n);
                    recovering = 0;
                }
                _ => {}
            }
            proptest::prop_assert_eq!(unstick.command(&phase).unwrap().is_some(), matches!(phase, Recovery::Recovering { .. }));
            pose = pose.compose(&Pose2::new(step, 0.0, turn));
        }
    }

    /// A robot that moves more than `still_m` or turns more than `still_rad` every step is
    /// never taken over.
    #[test]
    fn unstick_leaves_a_moving_robot_alone(
        moves in proptest::collection::vec((0.06f64..0.3, -0.05f64..0.05), 1..200),
    ) {
        let unstick = Unstick { window: 1, ..Unstick::default() };
        let mut phase = Recovery::START;
        let mut pose = Pose2::new(0.0, 0.0, 0.0);
        for (step, turn) in moves {
            phase = unstick.next(phase, pose);
            proptest::prop_assert!(unstick.command(&phase).unwrap().is_none(), "{:?}", phase);
            pose = pose.compose(&Pose2::new(step, 0.0, turn));
        }
    }
    /// From any pose within a few metres of a target, a robot that executes [`towards`]'s
    /// commands exactly ends within 2 cm and 2 degrees of it in 40 steps, whether it can strafe
    /// or not, and the command never exceeds full speed.
    #[test]
    fn towards_reaches_the_target(
        (x, y, yaw, tyaw) in (-3.0f64..3.0, -3.0f64..3.0, -3.2f64..3.2, -3.2f64..3.2),
        strafe in proptest::bool::ANY,
    ) {
        let limits = VelocityLimits { vx_mps: 0.5, vy_mps: if strafe { 0.5 } else { 0.0 }, wz_radps: 1.0 };
        let target = Pose2::new(0.0, 0.0, tyaw);
        let mut pose = Pose2::new(x, y, yaw);
        let period = 0.2;
        for _ in 0..(if strafe { 40 } else { 80 }) {
            let a = towards(&pose, &target, &limits, period).unwrap();
            let [vx, vy, wz] = a.to_velocity(&limits);
            // Body-frame velocities integrated in small sub-steps.
            for _ in 0..10 {
                let dt = period / 10.0;
                pose = pose.compose(&Pose2::new(vx * dt, vy * dt, wz * dt));
            }
        }
        let rel = pose.inverse().compose(&target);
        proptest::prop_assert!(rel.x.hypot(rel.y) < 0.02 && rel.yaw.abs() < 0.035, "{:?} from {:?}", rel, (x, y, yaw));
    }

    /// Over any run of cosines along a path: the finish takes over only after the cosine has
    /// fallen `drop` below a view at or above `near` that it has not been back to, remembers
    /// only views at or above `near`, each better than the last, and returns to each at most
    /// once.
    #[test]
    fn the_return_starts_only_after_the_view_fell(
        cosines in proptest::collection::vec(0.0f32..1.0, 1..120),
    ) {
        let back = ReturnToBest { max_steps: 5, ..ReturnToBest::default() };
        let mut phase = Retrace::START;
        let mut returned_to: Vec<f32> = Vec::new();
        for (i, &c) in cosines.iter().enumerate() {
            let pose = Pose2::new(i as f64, 0.0, 0.0);
            let next = back.next(phase, c, pose);
            match (phase, next) {
                (Retrace::Driving { best, tried }, Retrace::Returning { best: to, .. }) => {
                    proptest::prop_assert!(!tried && best == Some(to) && c < to.cosine - back.drop);
                    proptest::prop_assert!(!returned_to.contains(&to.cosine), "twice to {}", to.cosine);
                    returned_to.push(to.cosine);
                }
                (Retrace::Driving { best, .. }, Retrace::Driving { best: Some(now), tried }) if best != Some(now) => {
                    proptest::prop_assert!(now.cosine >= back.near && now.cosine == c && !tried);
                    proptest::prop_assert!(best.is_none_or(|b| c > b.cosine));
                }
                (Retrace::Driving { .. }, other) => {
                    proptest::prop_assert!(matches!(other, Retrace::Driving { .. }), "{:?}", other);
                }
                _ => {}
            }
            phase = next;
        }
    }

    /// Over any run of cosines and agent actions: a turn starts only at `near` with a slow
    /// agent; its command stays within
    /// [min_yaw_rate, yaw_rate] and reverses exactly when the cosine fell; no turn outlasts
    /// `max_steps`; after a turn gives up none starts until the view has left `near`.
    #[test]
    fn the_finish_climbs_the_cosine_within_its_limits(
        steps in proptest::collection::vec((0.6f32..1.0, 0.0f32..0.6, -1.0f32..1.0), 1..80),
    ) {
        let turn = TurnToMatch { max_steps: 7, ..TurnToMatch::default() };
        let mut phase = Finish::Driving { gave_up: false };
        for &(c, vx, agent_wz) in &steps {
            let next = turn.next(phase, c, Action::new(vx, 0.0, agent_wz).unwrap());
            if (c < turn.near || vx > turn.slow) && matches!(phase, Finish::Driving { .. }) {
                let driving = matches!(next, Finish::Driving { .. });
                proptest::prop_assert!(driving, "no turn starts here");
            }
            if c < turn.near && matches!(phase, Finish::Driving { .. }) {
                proptest::prop_assert_eq!(next, Finish::Driving { gave_up: false });
            }
            match (phase, next) {
                (_, Finish::Turning { wz, steps, .. }) => {
                    proptest::prop_assert!(wz.abs() >= turn.min_yaw_rate && wz.abs() <= turn.yaw_rate);
                    proptest::prop_assert!(steps >= 1 && steps <= turn.max_steps);
                    if let Finish::Turning { cosine, wz: before, .. } = phase {
                        proptest::prop_assert_eq!(wz.signum() != before.signum(), c < cosine);
                    } else {
                        proptest::prop_assert_eq!(phase, Finish::Driving { gave_up: false });
                        proptest::prop_assert_eq!(wz, turn.yaw_rate.copysign(agent_wz));
                    }
                }
                (Finish::Driving { gave_up: true }, Finish::Driving { gave_up }) => {
                    proptest::prop_assert_eq!(gave_up, c >= turn.near);
                }
                _ => {}
            }
            phase = next;
        }
    }

    /// Over any run of test verdicts and similarities: arrival is declared only after the test
    /// has accepted, at most `max_steps` observations later, and never while the similarity is
    /// still rising within that limit; once declared it stays declared.
    #[test]
    fn peak_arrival_only_delays_the_tests_verdict(
        max_steps in 0u32..6,
        steps in proptest::collection::vec((proptest::bool::weighted(0.2), 0.0f32..1.0), 1..60),
    ) {
        let peak = Peak { max_steps };
        let mut phase = Approach::Driving;
        let mut accepted_at = None;
        for (i, &(accepted, s)) in steps.iter().enumerate() {
            let next = peak.next(phase, accepted, s);
            if phase == Approach::Driving && accepted {
                accepted_at = Some(i);
            }
            match (phase, next) {
                (Approach::Arrived, n) => proptest::prop_assert_eq!(n, Approach::Arrived),
                (Approach::Driving, Approach::Driving) => proptest::prop_assert!(!accepted),
                (Approach::Driving, n) => {
                    let expected = if max_steps == 0 { Approach::Arrived } else { Approach::Rising { similarity: s, steps: 0 } };
                    proptest::prop_assert_eq!(n, expected);
                }
                (Approach::Rising { similarity, steps }, n) => {
                    proptest::prop_assert_eq!(Some(i - steps as usize - 1), accepted_at);
                    let rising = s > similarity && steps + 1 < max_steps;
                    proptest::prop_assert_eq!(n == Approach::Arrived, !rising);
                }
            }
            if next == Approach::Arrived && phase != Approach::Arrived {
                let at = accepted_at.expect("arrival only after the test accepted");
                proptest::prop_assert!(i - at <= max_steps as usize);
            }
            phase = next;
        }
    }
}

/// A complete recording is kept when asked for again with the same robot and settings, and
/// refused by name (not silently reused) for other settings or another length.
#[test]
fn a_recording_is_kept_only_for_the_same_robot_and_settings() {
    use minav_core::loops::collect_recording;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let cfg = CollectConfig { total_steps: 12, steps_per_episode: 6, ..CollectConfig::default() };
    let settings = serde_json::json!({ "minutes": 1.0, "robot": { "odometry": "go2" } });
    let run = |settings: &serde_json::Value, cfg: &CollectConfig| {
        let mut robot = line_robot(0.0);
        collect_recording(&mut robot, &mut Forward(3), "forward", &rec, cfg, 1, settings.clone(), &mut |_| {
            ControlFlow::Continue(())
        })
    };
    assert_eq!(run(&settings, &cfg).unwrap().unwrap().steps, 12);
    assert!(run(&settings, &cfg).unwrap().is_none(), "the same recording again is kept");
    let other = serde_json::json!({ "minutes": 1.0 });
    let e = run(&other, &cfg).unwrap_err().to_string();
    assert!(e.contains("meta.json") && e.contains("odometry") && e.contains("another directory"), "{e}");
    let e = run(&settings, &CollectConfig { total_steps: 13, ..cfg }).unwrap_err().to_string();
    assert!(e.contains("12 steps"), "{e}");
}
