//! The conformance kit: checks any implementation of the five traits and of [`ArrivalTest`]
//! against their contracts, a fake robot ([`FakeRobot`]) to test loops, agents and arrival tests
//! against, an encoder as small as one can be ([`MeanColourEncoder`]) to test encoder wrappers
//! with, and proptest strategies for the shared types. Enabled by the `testing` feature.
//!
//! Every built-in implementation in the minav crates passes these checks in its own tests; run
//! them on yours:
//!
//! ```
//! use minav_core::testing::check_noise;
//! use minav_core::{NoiseProcess, Result};
//! use rand::Rng;
//!
//! struct Zero;
//! impl NoiseProcess for Zero {
//!     fn dims(&self) -> usize { 3 }
//!     fn sample(&mut self, _rng: &mut dyn Rng, out: &mut [f32]) -> Result<()> {
//!         if out.len() != 3 { return Err(minav_core::Error::shape("out", 3, out.len())); }
//!         out.fill(0.0);
//!         Ok(())
//!     }
//! }
//! check_noise(&mut || Box::new(Zero), 100).unwrap();
//! ```

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use ndarray::Array2;
use rand::{RngExt, SeedableRng};

use crate::agent::{Batch, OfflineAgent};
use crate::arrival::ArrivalTest;
use crate::clock::{Clock, ManualClock};
use crate::encoder::Encoder;
use crate::error::Error;
use crate::frame_stack::STACK_LEN;
use crate::goal::{DatasetIndex, GoalRole, GoalSampler};
use crate::noise::NoiseProcess;
use crate::robot::Robot;
use crate::types::{Action, Observation, Pose2, RgbImage, VelocityLimits};

/// A broken contract: which check failed and what was seen.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("conformance check `{check}` failed: {detail}")]
pub struct Violation {
    /// The check's name.
    pub check: &'static str,
    /// What was seen.
    pub detail: String,
}

fn fail<T>(check: &'static str, detail: impl Into<String>) -> Result<T, Violation> {
    Err(Violation { check, detail: detail.into() })
}

fn ensure(cond: bool, check: &'static str, detail: impl FnOnce() -> String) -> Result<(), Violation> {
    if cond { Ok(()) } else { fail(check, detail()) }
}

fn rng(seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed)
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

/// Checks a [`NoiseProcess`]: dimensions and bounds agree, a wrong output length is an error
/// (not a panic), `steps` samples after a reset are finite and inside their bounds (across at
/// least one more reset), and two fresh instances driven by equally seeded RNGs give identical
/// samples.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_noise(make: &mut dyn FnMut() -> Box<dyn NoiseProcess>, steps: usize) -> Result<(), Violation> {
    let run = |noise: &mut dyn NoiseProcess, seed: u64| -> Result<Vec<f32>, Violation> {
        let mut r = rng(seed);
        let dims = noise.dims();
        let bounds = noise.bounds();
        let mut out = vec![0f32; dims];
        let mut all = Vec::with_capacity(steps * dims);
        noise.reset(&mut r).or_else(|e| fail("reset", e.to_string()))?;
        for t in 0..steps {
            if t == steps / 2 {
                noise.reset(&mut r).or_else(|e| fail("reset", e.to_string()))?;
            }
            noise.sample(&mut r, &mut out).or_else(|e| fail("sample", e.to_string()))?;
            for (d, (&v, &(lo, hi))) in out.iter().zip(&bounds).enumerate() {
                ensure(v.is_finite() && v >= lo && v <= hi, "sample in bounds", || {
                    format!("step {t}, dimension {d}: {v} outside [{lo}, {hi}]")
                })?;
            }
            all.extend_from_slice(&out);
        }
        Ok(all)
    };
    let mut a = make();
    let dims = a.dims();
    ensure(dims > 0, "dims", || "dims() is 0".into())?;
    let bounds = a.bounds();
    ensure(bounds.len() == dims, "bounds", || format!("{} bounds for {dims} dimensions", bounds.len()))?;
    for (d, &(lo, hi)) in bounds.iter().enumerate() {
        ensure(lo.is_finite() && hi.is_finite() && lo <= hi, "bounds", || format!("dimension {d}: [{lo}, {hi}]"))?;
    }
    let mut wrong = vec![0f32; dims + 1];
    ensure(a.sample(&mut rng(0), &mut wrong).is_err(), "wrong output length", || {
        format!("sample() accepted an output of length {} for {dims} dimensions", dims + 1)
    })?;
    let mut a = make();
    let first = run(&mut *a, 11)?;
    let mut b = make();
    let second = run(&mut *b, 11)?;
    ensure(first == second, "determinism", || {
        "two fresh instances with equally seeded RNGs gave different samples".into()
    })
}

/// Checks an [`Encoder`] on `images` (at least two): `dim() > 0`, a non-empty identity, `[B, d]`
/// finite output in input order for the batch, for an empty batch and for single images (each
/// equal to its row of the batch within 1e-4 relative), repeatable output, and embeddings from
/// `encode_with_patches` equal to `encode`'s with one patch grid per image if any.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_encoder(encoder: &mut dyn Encoder, images: &[RgbImage]) -> Result<(), Violation> {
    let d = encoder.dim();
    ensure(d > 0, "dim", || "dim() is 0".into())?;
    ensure(!encoder.identity().trim().is_empty(), "identity", || "identity() is empty".into())?;
    ensure(images.len() >= 2, "inputs", || "check_encoder needs at least two images".into())?;
    let batch = encoder.encode(images).or_else(|e| fail("encode", e.to_string()))?;
    ensure(batch.dim() == (images.len(), d), "batch shape", || {
        format!("{:?}, expected ({}, {d})", batch.dim(), images.len())
    })?;
    ensure(batch.iter().all(|v| v.is_finite()), "finite", || "non-finite embedding values".into())?;
    let empty = encoder.encode(&[]).or_else(|e| fail("encode empty batch", e.to_string()))?;
    ensure(empty.dim() == (0, d), "empty batch shape", || format!("{:?}, expected (0, {d})", empty.dim()))?;
    for (i, img) in images.iter().enumerate() {
        let one = encoder.encode(std::slice::from_ref(img)).or_else(|e| fail("encode one", e.to_string()))?;
        ensure(one.dim() == (1, d), "single shape", || format!("{:?}", one.dim()))?;
        for (j, (&x, &y)) in one.row(0).iter().zip(batch.row(i)).enumerate() {
            ensure(close(x, y, 1e-4), "batch independence", || {
                format!("image {i} alone gives {x} at {j}, in the batch {y}: results must not depend on the batch")
            })?;
        }
    }
    let again = encoder.encode(images).or_else(|e| fail("encode", e.to_string()))?;
    ensure(again.iter().zip(batch.iter()).all(|(a, b)| close(*a, *b, 1e-6)), "repeatable", || {
        "the same images encoded twice differ".into()
    })?;
    let full = encoder.encode_with_patches(images).or_else(|e| fail("encode_with_patches", e.to_string()))?;
    ensure(full.embeddings.iter().zip(batch.iter()).all(|(a, b)| close(*a, *b, 1e-4)), "encode_with_patches", || {
        "embeddings differ from encode()".into()
    })?;
    if let Some(p) = &full.patches {
        ensure(p.dim().0 == images.len() && p.dim().1 > 0 && p.dim().2 > 0, "patch shape", || {
            format!("{:?}", p.dim())
        })?;
        ensure(p.iter().all(|v| v.is_finite()), "finite patches", || "non-finite patch values".into())?;
    }
    Ok(())
}

/// Checks a [`GoalSampler`] on `data`: `draws` goals for random transitions in both roles are
/// valid goals of `data`, and equally seeded RNGs give the same goals.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_goal_sampler(sampler: &dyn GoalSampler, data: &DatasetIndex, draws: usize) -> Result<(), Violation> {
    let transitions = data.transitions();
    ensure(!transitions.is_empty(), "inputs", || "the dataset has no transitions".into())?;
    let draw = |seed: u64| -> Result<Vec<usize>, Violation> {
        let mut r = rng(seed);
        let mut out = Vec::with_capacity(2 * draws);
        for k in 0..draws {
            let i = transitions[r.random_range(0..transitions.len())];
            let role = if k % 2 == 0 { GoalRole::Critic } else { GoalRole::Actor };
            let g = sampler.sample_goal(i, role, data, &mut r).or_else(|e| fail("sample_goal", e.to_string()))?;
            ensure(g < data.len() && data.is_valid_goal(g), "valid goal", || {
                format!("transition {i} ({role:?}) got goal {g}, not a valid goal")
            })?;
            out.push(g);
        }
        Ok(out)
    };
    let a = draw(5)?;
    let b = draw(5)?;
    ensure(a == b, "determinism", || "equally seeded RNGs gave different goals".into())
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

fn temp_dir(tag: &str) -> PathBuf {
    let n = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    std::env::temp_dir().join(format!("minav-conformance-{tag}-{}-{n}", std::process::id()))
}

/// Checks an [`OfflineAgent`] made by `make` (which must build equal agents on every call):
/// `updates` updates on `batch` return finite metrics and count steps one by one; actions for the
/// batch's states are valid; an input of the wrong size is an error; `save` then `load` into a
/// fresh agent gives the same actions (1e-6) and step count; two fresh agents updated with
/// equally seeded RNGs act alike.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_agent(
    make: &mut dyn FnMut() -> Box<dyn OfflineAgent>,
    batch: &Batch,
    updates: usize,
) -> Result<(), Violation> {
    batch.validate().or_else(|e| fail("inputs", e.to_string()))?;
    let mut a = make();
    ensure(a.steps() == 0, "fresh steps", || format!("a fresh agent reports {} steps", a.steps()))?;
    let mut r = rng(3);
    for k in 0..updates {
        let m = a.update(batch, &mut r).or_else(|e| fail("update", e.to_string()))?;
        for (name, v) in &m {
            ensure(v.is_finite(), "finite metrics", || format!("update {k}: metric {name} = {v}"))?;
        }
        ensure(a.steps() == k as u64 + 1, "step count", || {
            format!("after {} updates steps() is {}", k + 1, a.steps())
        })?;
    }
    let actions = a.act_batch(batch.states.view(), batch.goals.view()).or_else(|e| fail("act_batch", e.to_string()))?;
    ensure(actions.dim() == (batch.len(), 3), "act_batch shape", || format!("{:?}", actions.dim()))?;
    for (i, row) in actions.rows().into_iter().enumerate() {
        let s = batch.states.row(i).to_vec();
        let g = batch.goals.row(i).to_vec();
        let one = a.act(&s, &g).or_else(|e| fail("act", e.to_string()))?;
        ensure(Action::new(row[0], row[1], row[2]).is_ok(), "valid actions", || format!("row {i}: {row:?}"))?;
        ensure(
            one.to_array().iter().zip(row.iter()).all(|(x, y)| close(*x, *y, 1e-5)),
            "act_batch matches act",
            || format!("row {i}: act {:?}, act_batch {row:?}", one.to_array()),
        )?;
    }
    let s0 = batch.states.row(0).to_vec();
    let g0 = batch.goals.row(0).to_vec();
    ensure(a.act(&s0[1..], &g0).is_err(), "wrong state size", || "act() accepted a state one value short".into())?;
    ensure(a.act(&s0, &g0[1..]).is_err(), "wrong goal size", || "act() accepted a goal one value short".into())?;
    let mut bad = s0.clone();
    bad[0] = f32::NAN;
    ensure(a.act(&bad, &g0).is_err(), "NaN state", || "act() accepted a NaN state".into())?;

    let dir = temp_dir("agent");
    let saved = a.save(&dir).or_else(|e| fail("save", e.to_string()));
    let result = saved.and_then(|()| {
        let mut b = make();
        b.load(&dir).or_else(|e| fail("load", e.to_string()))?;
        ensure(b.steps() == a.steps(), "save/load steps", || format!("{} after load, {} saved", b.steps(), a.steps()))?;
        let loaded =
            b.act_batch(batch.states.view(), batch.goals.view()).or_else(|e| fail("act_batch", e.to_string()))?;
        ensure(loaded.iter().zip(actions.iter()).all(|(x, y)| (x - y).abs() <= 1e-6), "save/load actions", || {
            "a loaded agent acts differently from the saved one".into()
        })
    });
    let _ = std::fs::remove_dir_all(&dir);
    result?;

    let mut c = make();
    let mut d = make();
    let (mut rc, mut rd) = (rng(9), rng(9));
    for _ in 0..updates.max(1) {
        c.update(batch, &mut rc).or_else(|e| fail("update", e.to_string()))?;
        d.update(batch, &mut rd).or_else(|e| fail("update", e.to_string()))?;
    }
    let ac: Array2<f32> =
        c.act_batch(batch.states.view(), batch.goals.view()).or_else(|e| fail("act_batch", e.to_string()))?;
    let ad = d.act_batch(batch.states.view(), batch.goals.view()).or_else(|e| fail("act_batch", e.to_string()))?;
    ensure(ac == ad, "determinism", || "two fresh agents updated with equally seeded RNGs act differently".into())
}

/// Checks an [`ArrivalTest`] for embeddings of dimension `dim`: a non-empty description; on
/// `cases` seeded pairs of unit-norm stacked states ([`STACK_LEN`] frames) and goals, and on
/// each goal's own view stacked, an answer and the same answer when asked again; a state one
/// value short, an empty state and an empty goal are errors, not answers.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_arrival_test(test: &dyn ArrivalTest, dim: usize, cases: usize) -> Result<(), Violation> {
    ensure(dim >= 2, "inputs", || "check_arrival_test needs dim >= 2".into())?;
    ensure(!test.describe().trim().is_empty(), "describe", || "describe() is empty".into())?;
    let mut r = rng(31);
    let mut unit = |n: usize| -> Vec<f32> {
        let mut v: Vec<f32> = (0..n).map(|_| r.random_range(-1.0..=1.0)).collect();
        for frame in v.chunks_mut(dim) {
            let norm = frame.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
            frame.iter_mut().for_each(|x| *x /= norm);
        }
        v
    };
    for k in 0..cases {
        let goal = unit(dim);
        let state = if k % 2 == 0 { unit(STACK_LEN * dim) } else { goal.repeat(STACK_LEN) };
        let first = test.arrived(&state, &goal).or_else(|e| fail("arrived", format!("case {k}: {e}")))?;
        let again = test.arrived(&state, &goal).or_else(|e| fail("arrived", format!("case {k}: {e}")))?;
        ensure(first == again, "repeatable", || format!("case {k}: {first} then {again} for the same inputs"))?;
    }
    let goal = unit(dim);
    let state = goal.repeat(STACK_LEN);
    for (what, s, g) in [
        ("a state one value short", &state[1..], &goal[..]),
        ("an empty state", &[], &goal[..]),
        ("an empty goal", &state[..], &[]),
    ] {
        ensure(test.arrived(s, g).is_err(), "wrong shape", || format!("{what} gave an answer, not an error"))?;
    }
    Ok(())
}

/// Checks a [`Robot`] over `steps` control steps: valid limits; `start`, `stop` and `shutdown`
/// succeed; observations have a non-empty frame, a finite timestamp that never goes backwards,
/// a finite pose and a non-negative obstacle distance when present; every command (zero, the
/// extremes and seeded random actions) returns a valid executed action; time advances through
/// `wait_until`.
///
/// # Errors
///
/// The first [`Violation`].
pub fn check_robot(robot: &mut dyn Robot, steps: usize) -> Result<(), Violation> {
    robot.limits().validate().or_else(|e| fail("limits", e.to_string()))?;
    robot.start().or_else(|e| fail("start", e.to_string()))?;
    let mut r = rng(21);
    let mut last_t = f64::NEG_INFINITY;
    let fixed =
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, -1.0, -1.0]];
    for k in 0..steps {
        let obs = robot.observe().or_else(|e| fail("observe", e.to_string()))?;
        ensure(obs.timestamp_s.is_finite() && obs.timestamp_s >= last_t, "monotonic time", || {
            format!("step {k}: timestamp {} after {last_t}", obs.timestamp_s)
        })?;
        last_t = obs.timestamp_s;
        ensure(obs.frame.width() > 0 && obs.frame.height() > 0, "frame", || "empty frame".into())?;
        if let Some(p) = obs.pose {
            ensure(p.is_finite(), "pose", || format!("step {k}: {p:?}"))?;
        }
        if let Some(d) = obs.nearest_obstacle_m {
            ensure(!d.is_nan() && d >= 0.0, "obstacle distance", || format!("step {k}: {d}"))?;
        }
        let a = fixed
            .get(k)
            .copied()
            .unwrap_or_else(|| [r.random_range(-1.0..=1.0), r.random_range(-1.0..=1.0), r.random_range(-1.0..=1.0)]);
        let action = Action::from_array(a).expect("in range");
        let executed = robot.command(action).or_else(|e| fail("command", e.to_string()))?;
        ensure(Action::from_array(executed.to_array()).is_ok(), "executed action", || format!("{executed:?}"))?;
        let now = robot.now_s();
        robot.wait_until(now + 0.2).or_else(|e| fail("wait_until", e.to_string()))?;
        ensure(robot.now_s() >= now + 0.2 - 1e-9, "wait_until", || {
            format!("asked for {} but the clock reads {}", now + 0.2, robot.now_s())
        })?;
    }
    robot.stop().or_else(|e| fail("stop", e.to_string()))?;
    robot.observe().or_else(|e| fail("observe after stop", e.to_string()))?;
    robot.shutdown().or_else(|e| fail("shutdown", e.to_string()))
}

/// What a [`FakeRobot`] sees from a pose.
pub type View = Box<dyn FnMut(&Pose2) -> crate::Result<RgbImage>>;

/// An encoder for tests: each image's mean red, green and blue, in [0, 1]. Deterministic, of
/// any image size, and changed by anything that changes the pixels (a codec's loss, a shift of
/// colour), which makes it the smallest stand-in for a real encoder in wrappers' tests.
#[derive(Debug, Clone, Copy, Default)]
pub struct MeanColourEncoder;

impl Encoder for MeanColourEncoder {
    fn dim(&self) -> usize {
        3
    }

    fn identity(&self) -> String {
        "mean-colour".into()
    }

    fn encode(&mut self, images: &[RgbImage]) -> crate::Result<Array2<f32>> {
        let mut out = Array2::zeros((images.len(), 3));
        for (mut row, img) in out.rows_mut().into_iter().zip(images) {
            let px = img.as_bytes().len() / 3;
            for (c, v) in row.iter_mut().enumerate() {
                *v = img.as_bytes().iter().skip(c).step_by(3).map(|&b| f32::from(b)).sum::<f32>() / px as f32 / 255.0;
            }
        }
        Ok(out)
    }
}

/// A robot made of plain kinematics, to test loops, agents, finishes and arrival tests without a
/// simulator: a body at [`pose`](FakeRobot::pose) that each command moves by the executed
/// velocity ([`Action::to_velocity`] under [`limits`](FakeRobot::limits)) for
/// [`dt_s`](FakeRobot::dt_s) seconds in its own frame, then held inside its box
/// ([`with_bounds`](FakeRobot::with_bounds)), as a safety layer holds a robot at a wall. Its frame is
/// whatever [`view`](FakeRobot::with_view) renders from the pose; its clock is a
/// [`ManualClock`] that only [`wait_until`](Robot::wait_until) moves; it reports its pose as
/// odometry unless [`blind`](FakeRobot::blind), and the distance to the nearest side of its box
/// as the nearest obstacle (none while unbounded). It records every command, counts
/// observations and stops, and can go silent after a given number of observations.
///
/// It passes [`check_robot`]:
///
/// ```
/// use minav_core::testing::{FakeRobot, check_robot};
/// use minav_core::{Action, Pose2, RgbImage, Robot};
///
/// // A robot in a 2 m box whose frame's red channel tells how far along x it is.
/// let mut robot = FakeRobot::new(Pose2::new(1.0, 0.0, 0.0))
///     .with_bounds([0.0, -1.0], [2.0, 1.0])
///     .with_view(|p| RgbImage::filled(4, 4, [(100.0 * p.x) as u8, 0, 0]));
/// check_robot(&mut robot, 20).unwrap();
///
/// let mut robot = FakeRobot::new(Pose2::new(1.0, 0.0, 0.0)).with_bounds([0.0, -1.0], [2.0, 1.0]);
/// for _ in 0..20 {
///     robot.command(Action::new(1.0, 0.0, 0.0).unwrap()).unwrap(); // 0.1 m a command
/// }
/// assert_eq!(robot.pose.x, 2.0, "held at the box's side");
/// assert_eq!(robot.commands.len(), 20);
/// ```
pub struct FakeRobot {
    /// The body's pose (m, rad): ground truth, and its odometry unless `blind`.
    pub pose: Pose2,
    /// What an action component of 1 moves it by (default [`VelocityLimits::default`]).
    pub limits: VelocityLimits,
    /// Seconds each command moves the body for (default 0.2: a 5 Hz loop).
    pub dt_s: f64,
    /// Observations carry no pose.
    pub blind: bool,
    /// `observe` fails with [`Error::Robot`] once this many observations have been made.
    pub silent_after: Option<u64>,
    /// Every command received, in order.
    pub commands: Vec<Action>,
    /// Observations made.
    pub observations: u64,
    /// Calls to `stop`.
    pub stops: u64,
    /// The box the body stays in, `([x_min, y_min], [x_max, y_max])`: checked once, so that
    /// `command` can clamp to it.
    bounds: ([f64; 2], [f64; 2]),
    clock: ManualClock,
    view: View,
}

impl FakeRobot {
    /// A robot at `pose` with the default limits, 0.2 s a command, no box, and a 4x4 grey view.
    pub fn new(pose: Pose2) -> Self {
        Self {
            pose,
            limits: VelocityLimits::default(),
            dt_s: 0.2,
            bounds: ([f64::NEG_INFINITY; 2], [f64::INFINITY; 2]),
            blind: false,
            silent_after: None,
            commands: Vec::new(),
            observations: 0,
            stops: 0,
            clock: ManualClock::new(0.0),
            view: Box::new(|_| RgbImage::filled(4, 4, [128, 128, 128])),
        }
    }

    /// The same robot seeing `view(pose)`.
    #[must_use]
    pub fn with_view(mut self, view: impl FnMut(&Pose2) -> crate::Result<RgbImage> + 'static) -> Self {
        self.view = Box::new(view);
        self
    }

    /// The same robot with these limits.
    #[must_use]
    pub fn with_limits(mut self, limits: VelocityLimits) -> Self {
        self.limits = limits;
        self
    }

    /// The same robot held inside `[x_min, y_min]`..`[x_max, y_max]` (infinite sides allowed).
    ///
    /// # Panics
    ///
    /// If a side is NaN or a minimum exceeds its maximum: a test's own mistake.
    #[must_use]
    pub fn with_bounds(mut self, min: [f64; 2], max: [f64; 2]) -> Self {
        assert!(min[0] <= max[0] && min[1] <= max[1], "FakeRobot bounds {min:?}..{max:?}: each minimum <= its maximum");
        self.bounds = (min, max);
        self
    }

    /// The box the body stays in, `([x_min, y_min], [x_max, y_max])` (default unbounded).
    pub fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        self.bounds
    }

    /// The distance to the box's nearest side; none while every side is infinitely far.
    fn nearest_side_m(&self) -> Option<f32> {
        let ([x0, y0], [x1, y1]) = self.bounds;
        let d = (self.pose.x - x0).min(x1 - self.pose.x).min(self.pose.y - y0).min(y1 - self.pose.y);
        d.is_finite().then_some(d.max(0.0) as f32)
    }
}

impl std::fmt::Debug for FakeRobot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FakeRobot")
            .field("pose", &self.pose)
            .field("limits", &self.limits)
            .field("dt_s", &self.dt_s)
            .field("bounds", &self.bounds)
            .field("blind", &self.blind)
            .field("commands", &self.commands.len())
            .field("observations", &self.observations)
            .field("stops", &self.stops)
            .field("now_s", &self.clock.now_s())
            .finish_non_exhaustive()
    }
}

impl Robot for FakeRobot {
    fn observe(&mut self) -> crate::Result<Observation> {
        if self.silent_after.is_some_and(|n| self.observations >= n) {
            return Err(Error::Robot(format!("the fake robot went silent after {} observations", self.observations)));
        }
        self.observations += 1;
        Ok(Observation {
            pose: (!self.blind).then_some(self.pose),
            nearest_obstacle_m: self.nearest_side_m(),
            ..Observation::new(self.clock.now_s(), (self.view)(&self.pose)?)
        })
    }

    fn command(&mut self, action: Action) -> crate::Result<Action> {
        self.commands.push(action);
        let [vx, vy, wz] = action.to_velocity(&self.limits);
        let moved = self.pose.compose(&Pose2::new(vx * self.dt_s, vy * self.dt_s, wz * self.dt_s));
        let ([x0, y0], [x1, y1]) = self.bounds;
        self.pose = Pose2::new(moved.x.clamp(x0, x1), moved.y.clamp(y0, y1), moved.yaw);
        Ok(action)
    }

    fn stop(&mut self) -> crate::Result<()> {
        self.stops += 1;
        Ok(())
    }

    fn limits(&self) -> VelocityLimits {
        self.limits
    }

    fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    fn wait_until(&mut self, t_s: f64) -> crate::Result<()> {
        self.clock.sleep_until(t_s);
        Ok(())
    }

    fn name(&self) -> String {
        "fake".into()
    }
}

/// proptest strategies for the shared types.
pub mod strategies {
    use proptest::prelude::*;

    use crate::types::{Action, Pose2, RgbImage};

    /// Any valid action.
    pub fn action() -> impl Strategy<Value = Action> {
        (-1.0f32..=1.0, -1.0f32..=1.0, -1.0f32..=1.0).prop_map(|(a, b, c)| Action::new(a, b, c).expect("in range"))
    }

    /// Raw components that may be invalid (NaN, infinite, out of range), for rejection tests.
    pub fn raw_action_components() -> impl Strategy<Value = [f32; 3]> {
        let c = prop_oneof![-2.0f32..2.0, Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)];
        [c.clone(), c.clone(), c]
    }

    /// A pose within `extent` metres of the origin, any heading.
    pub fn pose(extent: f64) -> impl Strategy<Value = Pose2> {
        (-extent..extent, -extent..extent, -std::f64::consts::PI..std::f64::consts::PI)
            .prop_map(|(x, y, t)| Pose2::new(x, y, t))
    }

    /// An RGB image of random size up to `max_w` x `max_h` and random content.
    pub fn image(max_w: u32, max_h: u32) -> impl Strategy<Value = RgbImage> {
        (1..=max_w, 1..=max_h).prop_flat_map(|(w, h)| {
            proptest::collection::vec(any::<u8>(), (w * h * 3) as usize)
                .prop_map(move |d| RgbImage::new(w, h, d).expect("sized"))
        })
    }

    /// An embedding of dimension `d` with values in [-1, 1].
    pub fn embedding(d: usize) -> impl Strategy<Value = Vec<f32>> {
        proptest::collection::vec(-1.0f32..1.0, d)
    }

    /// Episode lengths (each >= 2) for building datasets.
    pub fn episode_lengths(max_episodes: usize, max_len: usize) -> impl Strategy<Value = Vec<usize>> {
        proptest::collection::vec(2..=max_len.max(2), 1..=max_episodes.max(1))
    }
}
