//! The collect and navigate loops, written against the traits only.
//!
//! Both loops read time from the robot and wait through it ([`Robot::now_s`],
//! [`Robot::wait_until`]), so they run at wall-clock rate on hardware and as fast as the CPU
//! allows in a simulator. Both stop the robot on every exit path, including errors.

use std::ops::ControlFlow;

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::agent::OfflineAgent;
use crate::arrival::{ArrivalTest, SimilarityArrival};
use crate::encoder::Encoder;
use crate::error::{Error, Result};
use crate::frame_stack::{FrameStack, STACK_LEN};
use crate::noise::NoiseProcess;
use crate::recording::{EpisodeEnd, Frame, Record, RecordingWriter};
use crate::reward::{RewardConfig, similarity};
use crate::robot::Robot;
use crate::types::{Action, Pose2, RgbImage, VelocityLimits, wrap_angle};

/// What the collect loop does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollectConfig {
    /// Action steps in total (the budget). Default 18,000: one hour at 5 Hz.
    pub total_steps: u64,
    /// Steps per episode: one fresh noise sequence each. Default 2048. The last episode is
    /// shorter when the budget is not a multiple.
    pub steps_per_episode: u32,
    /// Action steps per second. Default 5.
    pub action_rate_hz: f64,
    /// JPEG quality of stored frames, 1 to 100. Default 90.
    pub jpeg_quality: u8,
    /// The id of the first episode (to continue a recording). Default 0.
    pub first_episode: u32,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self { total_steps: 18_000, steps_per_episode: 2048, action_rate_hz: 5.0, jpeg_quality: 90, first_episode: 0 }
    }
}

impl CollectConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.total_steps == 0 {
            return Err(Error::config("total_steps", self.total_steps, "must be >= 1"));
        }
        if self.steps_per_episode == 0 {
            return Err(Error::config("steps_per_episode", self.steps_per_episode, "must be >= 1"));
        }
        if !(self.action_rate_hz.is_finite() && self.action_rate_hz > 0.0) {
            return Err(Error::config("action_rate_hz", self.action_rate_hz, "must be finite and > 0"));
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(Error::config("jpeg_quality", self.jpeg_quality, "must be in 1..=100"));
        }
        Ok(())
    }

    /// The episode lengths the budget splits into.
    pub fn episode_lengths(&self) -> Vec<u32> {
        let full = self.total_steps / u64::from(self.steps_per_episode);
        let rest = (self.total_steps % u64::from(self.steps_per_episode)) as u32;
        let mut v = vec![self.steps_per_episode; full as usize];
        if rest > 0 {
            v.push(rest);
        }
        v
    }
}

/// Where a long loop is, passed to its progress callback.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Steps done.
    pub done: u64,
    /// Steps in total.
    pub total: u64,
    /// The current episode.
    pub episode: u32,
}

/// What the collect loop did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CollectSummary {
    /// Records written.
    pub steps: u64,
    /// Episodes started.
    pub episodes: u32,
    /// Steps where the safety layer changed the command.
    pub safety_modified: u64,
    /// The robot's clock at the first and last observation, seconds.
    pub time_span_s: (f64, f64),
    /// True if the progress callback asked to stop early.
    pub stopped_early: bool,
}

/// Runs `op`, then stops the robot whatever happened; an error from `op` wins over one from stop.
fn with_stop<T>(robot: &mut dyn Robot, op: impl FnOnce(&mut dyn Robot) -> Result<T>) -> Result<T> {
    let out = op(robot);
    let stopped = robot.stop();
    match (out, stopped) {
        (Err(e), _) => Err(e),
        (Ok(_), Err(e)) => Err(e),
        (Ok(v), Ok(())) => Ok(v),
    }
}

/// Explores with `noise` for `config.total_steps` steps and appends every step to `writer`:
/// the frame seen, the commanded and the executed action, the pose and the obstacle distance.
///
/// `progress` is called after every step; returning [`ControlFlow::Break`] stops cleanly (the
/// robot is stopped and the recording synced). The robot is stopped on every exit.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad config, [`Error::Shape`] if the noise does not have 3
/// dimensions, and any error of the robot, the noise or the writer.
pub fn collect(
    robot: &mut dyn Robot,
    noise: &mut dyn NoiseProcess,
    writer: &mut RecordingWriter,
    config: &CollectConfig,
    rng: &mut dyn Rng,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<CollectSummary> {
    config.validate()?;
    if noise.dims() != 3 {
        return Err(Error::shape("noise dimensions", 3, noise.dims()));
    }
    robot.start()?;
    let result = with_stop(robot, |robot| {
        let period = 1.0 / config.action_rate_hz;
        let mut summary =
            CollectSummary { steps: 0, episodes: 0, safety_modified: 0, time_span_s: (0.0, 0.0), stopped_early: false };
        let mut sample = [0f32; 3];
        let mut t_next = robot.now_s();
        'episodes: for (e, &len) in config.episode_lengths().iter().enumerate() {
            let episode = config.first_episode + e as u32;
            noise.reset(rng)?;
            summary.episodes += 1;
            for step in 0..len {
                let obs = robot.observe()?;
                noise.sample(rng, &mut sample)?;
                let commanded = Action::clamped(sample[0], sample[1], sample[2])?;
                let executed = robot.command(commanded)?;
                let end = if step + 1 == len { EpisodeEnd::Truncated } else { EpisodeEnd::Continues };
                writer.append(&Record {
                    timestamp_s: obs.timestamp_s,
                    episode,
                    step,
                    commanded,
                    executed,
                    pose: obs.pose,
                    nearest_obstacle_m: obs.nearest_obstacle_m,
                    measured: obs.velocity,
                    frame_captured_s: obs.frame_captured_s,
                    true_pose: obs.true_pose,
                    end,
                    frame: Frame::jpeg(&obs.frame, config.jpeg_quality)?,
                })?;
                if summary.steps == 0 {
                    summary.time_span_s.0 = obs.timestamp_s;
                }
                summary.time_span_s.1 = obs.timestamp_s;
                summary.steps += 1;
                summary.safety_modified += u64::from(executed != commanded);
                t_next += period;
                robot.wait_until(t_next)?;
                let p = Progress { done: summary.steps, total: config.total_steps, episode };
                if progress(&p).is_break() {
                    summary.stopped_early = true;
                    break 'episodes;
                }
            }
        }
        Ok(summary)
    });
    writer.sync()?;
    result
}

/// Explores with `noise` into a new recording in `dir`, as [`collect`] does, and finishes it:
/// the recording's meta names the robot, the noise (`noise_name`), the rate, the robot's limits
/// and `seed`, and keeps `config_json` (the settings that made it) as its `config`. The noise
/// draws from a ChaCha8 generator seeded with `seed`, so the same robot, noise and seed give
/// the same recording.
///
/// A complete recording of `config.total_steps` steps made by the same robot with the same
/// `config_json` already in `dir` is kept and `None` returned, so a pipeline run again does not
/// drive again.
///
/// # Errors
///
/// [`Error::Inconsistent`] when `dir` holds a recording of another length (or an unfinished
/// one), or one made by another robot or with other settings; [`collect`]'s and the writer's.
#[allow(clippy::too_many_arguments)]
pub fn collect_recording(
    robot: &mut dyn Robot,
    noise: &mut dyn NoiseProcess,
    noise_name: &str,
    dir: &std::path::Path,
    config: &CollectConfig,
    seed: u64,
    config_json: serde_json::Value,
    progress: &mut dyn FnMut(&Progress) -> ControlFlow<()>,
) -> Result<Option<CollectSummary>> {
    use rand::SeedableRng;
    config.validate()?;
    if dir.join("meta.json").exists() {
        let reader = crate::recording::RecordingReader::open(dir)?;
        let held_meta = reader.meta();
        let robot_name = robot.name();
        if held_meta.robot != robot_name || held_meta.config != config_json {
            return Err(Error::Inconsistent {
                path: dir.join("meta.json"),
                field: "config".into(),
                reason: format!(
                    "holds a recording made by {} with the settings {}, not by {robot_name} with {config_json}; \
                     remove it or choose another directory",
                    held_meta.robot, held_meta.config
                ),
            });
        }
        let held = reader.summary()?.records;
        if held == config.total_steps {
            return Ok(None);
        }
        return Err(Error::Inconsistent {
            path: dir.to_owned(),
            field: "records".into(),
            reason: format!(
                "holds a recording of {held} steps, not the {} asked for; remove it or choose another directory",
                config.total_steps
            ),
        });
    }
    let mut meta =
        crate::recording::RecordingMeta::new(robot.name(), noise_name, config.action_rate_hz, robot.limits());
    meta.seed = Some(seed);
    meta.config = config_json;
    let mut writer = RecordingWriter::create(dir, &meta)?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
    let summary = collect(robot, noise, &mut writer, config, &mut rng, progress)?;
    writer.finish()?;
    Ok(Some(summary))
}

/// What the navigate loop does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NavigateConfig {
    /// Actions at most before giving up. Default 300.
    pub max_steps: u32,
    /// Action steps per second. Default 5.
    pub action_rate_hz: f64,
    /// The arrival threshold delta_done.
    pub reward: RewardConfig,
    /// A finish near the goal: turn in place to match the view ([`TurnToMatch`]). Default:
    /// none (the agent acts at every step). In TOML, an empty `[turn_to_match]` table selects
    /// its defaults and `turn_to_match = false` switches it off ([`crate::switch`]).
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "crate::switch::table")]
    pub turn_to_match: Option<TurnToMatch>,
    /// Arrival at the view's peak rather than at its first match ([`Peak`]). Default: none
    /// (arrival is declared at the first observation the arrival test accepts). In TOML, an
    /// empty `[peak]` table selects its defaults, `peak = false` switches it off.
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "crate::switch::table")]
    pub peak: Option<Peak>,
    /// A finish for policies that pass their goal: drive back on odometry to the best view
    /// seen ([`ReturnToBest`]). Default: none. In TOML, an empty `[return_to_best]` table
    /// selects its defaults, `return_to_best = false` switches it off.
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "crate::switch::table")]
    pub return_to_best: Option<ReturnToBest>,
    /// A recovery for a robot that has stopped moving short of its goal: back off and turn
    /// ([`Unstick`]). Default: none. In TOML, an empty `[unstick]` table selects its defaults,
    /// `unstick = false` switches it off.
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "crate::switch::table")]
    pub unstick: Option<Unstick>,
}

impl Default for NavigateConfig {
    fn default() -> Self {
        Self {
            max_steps: 300,
            action_rate_hz: 5.0,
            reward: RewardConfig::default(),
            turn_to_match: None,
            peak: None,
            return_to_best: None,
            unstick: None,
        }
    }
}

/// Arrival at the peak of the view's similarity: once the arrival test accepts, the agent keeps
/// driving while the similarity of the stacked frames with the goal keeps rising, and arrival is
/// declared at the first observation where it does not (or after `max_steps` rising actions). A
/// policy that approaches its goal from behind sees the view match a few decimetres short of it
/// and would stop there; this lets it come the rest of the way. It never declares arrival where
/// the plain test would not have declared it earlier on the same path: it only delays the stop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Peak {
    /// Actions at most after the test first accepts. Default 10 (2 s at 5 Hz); 0 is the plain
    /// test.
    pub max_steps: u32,
}

impl Default for Peak {
    fn default() -> Self {
        Self { max_steps: 10 }
    }
}

/// Where a [`Peak`] arrival stands between two observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Approach {
    /// The arrival test has not accepted yet.
    Driving,
    /// The test accepted; the similarity has risen since.
    Rising {
        /// The similarity at the last observation.
        similarity: f32,
        /// Actions taken since the test accepted.
        steps: u32,
    },
    /// Arrival is declared.
    Arrived,
}

impl Peak {
    /// The next phase, from the last one, whether the arrival test accepts the latest
    /// observation (asked only while [`Approach::Driving`]) and that observation's similarity
    /// with the goal.
    pub fn next(&self, phase: Approach, accepted: bool, similarity: f32) -> Approach {
        match phase {
            Approach::Driving if !accepted => Approach::Driving,
            Approach::Driving if self.max_steps == 0 => Approach::Arrived,
            Approach::Driving => Approach::Rising { similarity, steps: 0 },
            Approach::Rising { similarity: last, steps } => {
                let steps = steps + 1;
                if similarity > last && steps < self.max_steps {
                    Approach::Rising { similarity, steps }
                } else {
                    Approach::Arrived
                }
            }
            Approach::Arrived => Approach::Arrived,
        }
    }
}

/// A test-time finish for policies that reach the goal's place but not its view and stop there:
/// once the latest frame's cosine with the goal reaches `near` while the agent asks for a
/// translation no faster than `slow`, the robot stops translating and turns in place,
/// climbing the cosine (it keeps its direction while the cosine rises and reverses, at half the
/// rate, when it falls), until the arrival test accepts. A turn, once started, lasts until then
/// or `max_steps`, and then hands back to the agent until the view has left `near` once, so a
/// view that only looks like the goal's cannot hold the robot. The first turn goes the way the
/// agent was turning.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TurnToMatch {
    /// The latest frame's cosine with the goal at which the turn starts. Default 0.8.
    pub near: f32,
    /// The fastest translation the agent may ask for (`|(vx, vy)|`, normalised) when a turn
    /// starts: a policy driving past a view like the goal's is left alone. Default 0.3 (use
    /// above 1.42 to start regardless).
    pub slow: f32,
    /// The first turn's yaw command, normalised (`wz`, in (0, 1]). Default 0.25.
    pub yaw_rate: f32,
    /// The smallest yaw command the reversals halve it to. Default 0.05.
    pub min_yaw_rate: f32,
    /// Turning steps at most before handing back to the agent. Default 25 (5 s at 5 Hz).
    pub max_steps: u32,
}

impl Default for TurnToMatch {
    fn default() -> Self {
        Self { near: 0.8, slow: 0.3, yaw_rate: 0.25, min_yaw_rate: 0.05, max_steps: 25 }
    }
}

/// Where a [`TurnToMatch`] finish stands between two observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Finish {
    /// The agent drives; `gave_up` after a turn that did not arrive, until the view leaves `near`.
    Driving {
        /// A turn ran out of steps and the view has stayed near since.
        gave_up: bool,
    },
    /// Turning in place.
    Turning {
        /// The cosine this turn last saw.
        cosine: f32,
        /// The yaw command (its sign the direction).
        wz: f32,
        /// Turning steps so far.
        steps: u32,
    },
}

impl TurnToMatch {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.near.is_finite() && self.near > -1.0 && self.near <= 1.0) {
            return Err(Error::config("turn_to_match.near", self.near, "must be in (-1, 1]"));
        }
        if !(self.slow.is_finite() && self.slow >= 0.0) {
            return Err(Error::config("turn_to_match.slow", self.slow, "must be finite and >= 0"));
        }
        if !(self.yaw_rate.is_finite() && self.yaw_rate > 0.0 && self.yaw_rate <= 1.0) {
            return Err(Error::config("turn_to_match.yaw_rate", self.yaw_rate, "must be in (0, 1]"));
        }
        if !(self.min_yaw_rate.is_finite() && self.min_yaw_rate > 0.0 && self.min_yaw_rate <= self.yaw_rate) {
            return Err(Error::config("turn_to_match.min_yaw_rate", self.min_yaw_rate, "must be in (0, yaw_rate]"));
        }
        if self.max_steps == 0 {
            return Err(Error::config("turn_to_match.max_steps", self.max_steps, "must be >= 1"));
        }
        Ok(())
    }

    /// The finish's next phase, from the last one, the latest frame's cosine with the goal `c`
    /// and the action the agent would take (which decides whether a turn starts, and its way).
    pub fn next(&self, phase: Finish, c: f32, agent: Action) -> Finish {
        let near = c >= self.near;
        let slow = agent.vx().hypot(agent.vy()) <= self.slow;
        match phase {
            Finish::Driving { gave_up } if gave_up || !near || !slow => Finish::Driving { gave_up: gave_up && near },
            Finish::Driving { .. } => Finish::Turning { cosine: c, wz: self.yaw_rate.copysign(agent.wz()), steps: 1 },
            Finish::Turning { steps, .. } if steps >= self.max_steps => Finish::Driving { gave_up: near },
            Finish::Turning { cosine, wz, steps } => {
                let wz = if c < cosine { -(wz * 0.5).abs().max(self.min_yaw_rate).copysign(wz) } else { wz };
                Finish::Turning { cosine: c, wz, steps: steps + 1 }
            }
        }
    }
}

/// A test-time finish for policies that find their goal's view and drive on past it: the robot
/// remembers the odometry pose of the best view it has seen (the latest frame's cosine with the
/// goal, once at least `near`), and when the cosine has fallen `drop` below that best, it stops
/// following the agent, drives back to that pose on odometry ([`towards`]) and stands still
/// there for `settle_steps` observations, so that the stacked frames are all that view and the
/// arrival test judges it. Then the agent drives again; the robot returns again only to a
/// better view. The test alone declares arrival: this finish only decides where the robot is
/// when it looks.
///
/// It needs a robot that reports a pose ([`crate::Observation::pose`]); without one it never
/// acts. Odometry drift over the metres since the best view is the only error it adds. It
/// drives straight back, not along the path it came, so a best view behind a corner is reached
/// only as far as the robot's safety layer lets it, and the return gives up after `max_steps`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReturnToBest {
    /// The latest frame's cosine with the goal from which a view is remembered. Default 0.8.
    pub near: f32,
    /// How far the cosine must fall below the best view's before the robot returns. Default
    /// 0.15.
    pub drop: f32,
    /// Distance from the remembered pose at which the return ends, metres. Default 0.03.
    pub tolerance_m: f64,
    /// Heading error at which the return ends, radians. Default 0.05 (about 3 degrees).
    pub tolerance_rad: f64,
    /// Observations standing still at the remembered pose. Default 4 (the frame stack's length).
    pub settle_steps: u32,
    /// Returning steps at most (5 Hz: 8 s by default); a return that takes longer gives up.
    /// Default 40.
    pub max_steps: u32,
}

impl Default for ReturnToBest {
    fn default() -> Self {
        Self {
            near: 0.8,
            drop: 0.15,
            tolerance_m: 0.03,
            tolerance_rad: 0.05,
            settle_steps: STACK_LEN as u32,
            max_steps: 40,
        }
    }
}

/// A view [`ReturnToBest`] remembers: its cosine with the goal and where it was seen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestView {
    /// The latest frame's cosine with the goal there.
    pub cosine: f32,
    /// The odometry pose it was seen from.
    pub pose: Pose2,
}

/// Where a [`ReturnToBest`] finish stands between two observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Retrace {
    /// The agent drives, with the best view so far; `tried` once the robot has returned to it.
    Driving {
        /// The best view seen at or above `near`.
        best: Option<BestView>,
        /// The robot has been back to `best` (it returns again only to a better one).
        tried: bool,
    },
    /// Driving back to the best view.
    Returning {
        /// Where to.
        best: BestView,
        /// Returning steps so far.
        steps: u32,
    },
    /// Standing still at the best view.
    Settling {
        /// The view.
        best: BestView,
        /// Observations so far.
        steps: u32,
    },
}

impl Retrace {
    /// The state before the first observation.
    pub const START: Retrace = Retrace::Driving { best: None, tried: false };
}

impl ReturnToBest {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.near.is_finite() && self.near > -1.0 && self.near <= 1.0) {
            return Err(Error::config("return_to_best.near", self.near, "must be in (-1, 1]"));
        }
        if !(self.drop.is_finite() && self.drop > 0.0) {
            return Err(Error::config("return_to_best.drop", self.drop, "must be finite and > 0"));
        }
        for (field, v) in
            [("return_to_best.tolerance_m", self.tolerance_m), ("return_to_best.tolerance_rad", self.tolerance_rad)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        if self.max_steps == 0 {
            return Err(Error::config("return_to_best.max_steps", self.max_steps, "must be >= 1"));
        }
        Ok(())
    }

    /// The next phase, from the last one, the latest frame's cosine with the goal `c` and the
    /// pose it was seen from.
    pub fn next(&self, phase: Retrace, c: f32, pose: Pose2) -> Retrace {
        let better = |best: Option<BestView>| c >= self.near && best.is_none_or(|b| c > b.cosine);
        let here = BestView { cosine: c, pose };
        match phase {
            Retrace::Driving { best, .. } if better(best) => Retrace::Driving { best: Some(here), tried: false },
            Retrace::Driving { best: Some(best), tried: false } if c < best.cosine - self.drop => {
                self.returning(best, pose, 0)
            }
            Retrace::Driving { .. } => phase,
            // A better view on the way back is where to stand.
            Retrace::Returning { best, .. } if better(Some(best)) => self.settling(here, 0),
            Retrace::Returning { best, steps } if steps >= self.max_steps => {
                Retrace::Driving { best: Some(best), tried: true }
            }
            Retrace::Returning { best, steps } => self.returning(best, pose, steps),
            Retrace::Settling { best, steps } => self.settling(best, steps),
        }
    }

    /// Returning to `best` from `pose` (`steps` so far), or settling there when within tolerance.
    fn returning(&self, best: BestView, pose: Pose2, steps: u32) -> Retrace {
        if within(&pose, &best.pose, self.tolerance_m, self.tolerance_rad) {
            self.settling(best, 0)
        } else {
            Retrace::Returning { best, steps: steps + 1 }
        }
    }

    /// One more observation standing at `best` (`steps` so far), then the agent again.
    fn settling(&self, best: BestView, steps: u32) -> Retrace {
        if steps < self.settle_steps {
            Retrace::Settling { best, steps: steps + 1 }
        } else {
            Retrace::Driving { best: Some(best), tried: true }
        }
    }

    /// The command the finish gives in `phase` at `pose` (`None`: the agent's), for a robot
    /// with `limits` acting every `period_s` seconds.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidAction`] only for a non-finite pose.
    pub fn command(
        &self,
        phase: &Retrace,
        pose: &Pose2,
        limits: &VelocityLimits,
        period_s: f64,
    ) -> Result<Option<Action>> {
        match phase {
            Retrace::Driving { .. } => Ok(None),
            Retrace::Settling { .. } => Ok(Some(Action::ZERO)),
            Retrace::Returning { best, .. } => Ok(Some(towards(pose, &best.pose, limits, period_s)?)),
        }
    }
}

/// A recovery for a robot that has stopped moving: a deterministic policy facing a wall sees
/// the same frames, asks for the same action, is held by the safety layer, and stays there for
/// the rest of the attempt. Once the robot has stayed within `still_m` and `still_rad` of one
/// pose for `window` observations without the arrival test accepting, the robot backs off for
/// `back_steps` actions and turns in place for `turn_steps` (counter-clockwise the first time,
/// then the other way each time after), and the agent drives again from the new view. Like
/// [`ReturnToBest`] it follows the robot's odometry ([`crate::Observation::pose`]) and never
/// acts without it. It watches the robot, not who drives it: a turn finish that has stopped
/// turning, or a return held at a wall, is recovered from too ([`ReturnToBest`]'s settling,
/// shorter than the window, is not). A recovery replaces whatever the agent and the other
/// finishes ask for until it is done; it never declares arrival.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Unstick {
    /// Observations within `still_m` and `still_rad` of one pose that count as stuck. Default
    /// 10 (2 s at 5 Hz: longer than [`ReturnToBest`]'s settling).
    pub window: u32,
    /// Metres. Default 0.05.
    pub still_m: f64,
    /// Radians. Default 0.1.
    pub still_rad: f64,
    /// Actions backing off. Default 3.
    pub back_steps: u32,
    /// The backing off's speed, normalised (`-vx`, in [0, 1]). Default 0.5.
    pub reverse: f32,
    /// Actions turning in place after backing off. Default 8 (1.6 rad at 1 rad/s and 5 Hz).
    pub turn_steps: u32,
    /// The turn's yaw command, normalised (in (0, 1]). Default 1.
    pub yaw_rate: f32,
}

impl Default for Unstick {
    fn default() -> Self {
        Self { window: 10, still_m: 0.05, still_rad: 0.1, back_steps: 3, reverse: 0.5, turn_steps: 8, yaw_rate: 1.0 }
    }
}

/// Where an [`Unstick`] recovery stands between two observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Recovery {
    /// The agent drives; the robot has stayed near `anchor` for `still` observations.
    Watching {
        /// The pose the robot has not left, from the first observation after a move.
        anchor: Option<Pose2>,
        /// Observations near it so far.
        still: u32,
        /// Recoveries so far (their parity sets the next turn's way).
        done: u32,
    },
    /// Backing off, then turning: `step` actions into recovery number `done + 1`.
    Recovering {
        /// Recovery actions taken so far.
        step: u32,
        /// Recoveries before this one.
        done: u32,
    },
}

impl Recovery {
    /// Before the first observation.
    pub const START: Self = Self::Watching { anchor: None, still: 0, done: 0 };
}

impl Unstick {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.window == 0 {
            return Err(Error::config("unstick.window", self.window, "must be >= 1"));
        }
        for (field, v) in [("unstick.still_m", self.still_m), ("unstick.still_rad", self.still_rad)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, v, "must be finite and > 0"));
            }
        }
        if !(self.reverse.is_finite() && (0.0..=1.0).contains(&self.reverse)) {
            return Err(Error::config("unstick.reverse", self.reverse, "must be in [0, 1]"));
        }
        if !(self.yaw_rate.is_finite() && self.yaw_rate > 0.0 && self.yaw_rate <= 1.0) {
            return Err(Error::config("unstick.yaw_rate", self.yaw_rate, "must be in (0, 1]"));
        }
        if self.back_steps.saturating_add(self.turn_steps) == 0 {
            return Err(Error::config("unstick.turn_steps", self.turn_steps, "back_steps + turn_steps must be >= 1"));
        }
        Ok(())
    }

    /// The next phase, from the last one and the pose of this observation.
    pub fn next(&self, phase: Recovery, pose: Pose2) -> Recovery {
        match phase {
            Recovery::Watching { anchor: Some(anchor), still, done } => {
                if !within(&anchor, &pose, self.still_m, self.still_rad) {
                    Recovery::Watching { anchor: Some(pose), still: 0, done }
                } else if still + 1 >= self.window {
                    Recovery::Recovering { step: 0, done }
                } else {
                    Recovery::Watching { anchor: Some(anchor), still: still + 1, done }
                }
            }
            Recovery::Watching { anchor: None, done, .. } => Recovery::Watching { anchor: Some(pose), still: 0, done },
            Recovery::Recovering { step, done } if step + 1 >= self.back_steps.saturating_add(self.turn_steps) => {
                Recovery::Watching { anchor: Some(pose), still: 0, done: done.wrapping_add(1) }
            }
            Recovery::Recovering { step, done } => Recovery::Recovering { step: step + 1, done },
        }
    }

    /// The command in `phase` (`None`: the agent's, or another finish's).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidAction`] only for a `reverse` or `yaw_rate` that is not finite (which
    /// [`Unstick::validate`] refuses).
    pub fn command(&self, phase: &Recovery) -> Result<Option<Action>> {
        let Recovery::Recovering { step, done } = *phase else { return Ok(None) };
        let action = if step < self.back_steps {
            Action::clamped(-self.reverse, 0.0, 0.0)?
        } else {
            Action::clamped(0.0, 0.0, if done % 2 == 0 { self.yaw_rate } else { -self.yaw_rate })?
        };
        Ok(Some(action))
    }
}

/// Whether `b` lies within `m` metres and `rad` radians (of heading) of `a`; a non-finite pose
/// is within nothing.
fn within(a: &Pose2, b: &Pose2, m: f64, rad: f64) -> bool {
    let rel = a.inverse().compose(b);
    rel.x.hypot(rel.y) <= m && rel.yaw.abs() <= rad
}

/// A proportional command from `pose` towards `target`, closing half the remaining error per
/// step (in the robot's frame, each axis limited to full speed). A robot that cannot strafe
/// (`vy_mps == 0`) turns to face the target's position, drives to it, then turns to its heading.
///
/// # Errors
///
/// [`Error::InvalidAction`] only for non-finite poses.
pub fn towards(pose: &Pose2, target: &Pose2, limits: &VelocityLimits, period_s: f64) -> Result<Action> {
    let rel = pose.inverse().compose(target);
    // The normalised command that closes half of an error `e` on an axis of top speed `top`.
    let gain = |e: f64, top: f64| if top > 0.0 { (0.5 * e / (top * period_s)) as f32 } else { 0.0 };
    if limits.vy_mps > 0.0 {
        return Action::clamped(gain(rel.x, limits.vx_mps), gain(rel.y, limits.vy_mps), gain(rel.yaw, limits.wz_radps));
    }
    if rel.x.hypot(rel.y) < 0.02 {
        return Action::clamped(0.0, 0.0, gain(rel.yaw, limits.wz_radps));
    }
    // Face the target's position forwards or backwards, whichever is nearer, then drive at it
    // while steering onto it.
    let bearing = rel.y.atan2(rel.x);
    let face =
        if bearing.abs() > std::f64::consts::FRAC_PI_2 { wrap_angle(bearing + std::f64::consts::PI) } else { bearing };
    let drive = if face.abs() > 0.3 { 0.0 } else { gain(rel.x, limits.vx_mps) };
    Action::clamped(drive, 0.0, gain(face, limits.wz_radps))
}

impl NavigateConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.max_steps == 0 {
            return Err(Error::config("max_steps", self.max_steps, "must be >= 1"));
        }
        if !(self.action_rate_hz.is_finite() && self.action_rate_hz > 0.0) {
            return Err(Error::config("action_rate_hz", self.action_rate_hz, "must be finite and > 0"));
        }
        if let Some(t) = &self.turn_to_match {
            t.validate()?;
        }
        if let Some(r) = &self.return_to_best {
            r.validate()?;
        }
        if let Some(u) = &self.unstick {
            u.validate()?;
        }
        self.reward.validate()
    }
}

/// How a navigation attempt ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NavigateOutcome {
    /// The arrival test said the robot is at the goal (the method's: S(s_t, g) >= delta_done).
    pub declared_arrival: bool,
    /// Actions taken.
    pub steps: u32,
    /// `steps / action_rate_hz`, seconds.
    pub time_s: f64,
    /// S(s_t, g) at the last observation.
    pub final_similarity: f32,
    /// The pose at every observation, when the robot reports one.
    pub path: Vec<Pose2>,
}

/// Encodes one image (a goal photo, or the current frame) into its embedding.
///
/// # Errors
///
/// The encoder's error, or [`Error::Shape`] if it does not return one row of `dim()` values, or
/// [`Error::NonFinite`].
pub fn encode_goal(encoder: &mut dyn Encoder, image: &RgbImage) -> Result<Vec<f32>> {
    let emb = encoder.encode(std::slice::from_ref(image))?;
    if emb.dim() != (1, encoder.dim()) {
        return Err(Error::shape("encoder output", format!("[1, {}]", encoder.dim()), format!("{:?}", emb.dim())));
    }
    let v = emb.row(0).to_vec();
    crate::error::ensure_finite("encoder output", &v)?;
    Ok(v)
}

/// Drives towards the goal embedding `goal` with `agent`, until the agent's view matches the
/// goal (S >= delta_done: it declares arrival) or `max_steps` actions have been taken. The robot
/// is stopped on every exit. [`navigate_until`] with another [`ArrivalTest`].
///
/// # Errors
///
/// [`Error::Shape`] if the goal's length differs from the encoder's dimension, and any error of
/// the robot, encoder or agent.
pub fn navigate(
    robot: &mut dyn Robot,
    encoder: &mut dyn Encoder,
    agent: &dyn OfflineAgent,
    goal: &[f32],
    config: &NavigateConfig,
) -> Result<NavigateOutcome> {
    let arrival = SimilarityArrival { delta_done: config.reward.delta_done };
    navigate_until(robot, encoder, agent, goal, &arrival, config)
}

/// As [`navigate`], with arrival declared when `arrival` says so (checked at every observation,
/// before acting); `config.reward.delta_done` is then unused. With `config.turn_to_match` the
/// [`TurnToMatch`] finish replaces the agent's action while it turns; with `config.peak`
/// arrival waits for the similarity's [`Peak`] once `arrival` has accepted (and the attempt
/// counts as arrived if `max_steps` ends it in between); with `config.return_to_best` the
/// [`ReturnToBest`] finish replaces the agent's (and the turn's) action while it returns to a
/// view or stands at it; with `config.unstick` the [`Unstick`] recovery replaces all of them
/// while it backs off and turns.
///
/// # Errors
///
/// As [`navigate`], any error of the arrival test, and [`Error::NonFinite`] for a robot pose
/// that is not finite while `config.return_to_best` or `config.unstick` needs it.
pub fn navigate_until(
    robot: &mut dyn Robot,
    encoder: &mut dyn Encoder,
    agent: &dyn OfflineAgent,
    goal: &[f32],
    arrival: &dyn ArrivalTest,
    config: &NavigateConfig,
) -> Result<NavigateOutcome> {
    config.validate()?;
    if goal.len() != encoder.dim() {
        return Err(Error::shape("goal embedding", encoder.dim(), goal.len()));
    }
    crate::error::ensure_finite("goal embedding", goal)?;
    robot.start()?;
    with_stop(robot, |robot| {
        let period = 1.0 / config.action_rate_hz;
        let mut stack = FrameStack::new(STACK_LEN, encoder.dim())?;
        let mut path = Vec::new();
        let mut t_next = robot.now_s();
        let mut steps = 0u32;
        let mut finish = Finish::Driving { gave_up: false };
        let mut approach = Approach::Driving;
        let mut retrace = Retrace::START;
        let mut recovery = Recovery::START;
        let limits = robot.limits();
        loop {
            let obs = robot.observe()?;
            if let Some(p) = obs.pose {
                path.push(p);
            }
            stack.push(&encode_goal(encoder, &obs.frame)?)?;
            let state = stack.state();
            let accepted = approach == Approach::Driving && arrival.arrived(&state, goal)?;
            approach = match &config.peak {
                Some(peak) => peak.next(approach, accepted, similarity(&state, goal)?),
                None if accepted => Approach::Arrived,
                None => Approach::Driving,
            };
            if approach == Approach::Arrived || steps >= config.max_steps {
                return Ok(NavigateOutcome {
                    declared_arrival: approach != Approach::Driving,
                    steps,
                    time_s: f64::from(steps) / config.action_rate_hz,
                    final_similarity: similarity(&state, goal)?,
                    path,
                });
            }
            let mut action = agent.act(&state, goal)?;
            let pose = match obs.pose {
                Some(p) if config.return_to_best.is_some() || config.unstick.is_some() => {
                    crate::error::ensure_finite(
                        "the robot's pose (x, y, yaw)",
                        &[p.x as f32, p.y as f32, p.yaw as f32],
                    )?;
                    Some(p)
                }
                _ => None,
            };
            if config.turn_to_match.is_some() || config.return_to_best.is_some() {
                // The finishes follow the latest frame alone.
                let c = crate::reward::cosine(&state[state.len() - goal.len()..], goal);
                if let Some(turn) = &config.turn_to_match {
                    finish = turn.next(finish, c, action);
                    if let Finish::Turning { wz, .. } = finish {
                        action = Action::new(0.0, 0.0, wz)?;
                    }
                }
                if let (Some(back), Some(pose)) = (&config.return_to_best, pose) {
                    retrace = back.next(retrace, c, pose);
                    if let Some(a) = back.command(&retrace, &pose, &limits, period)? {
                        action = a;
                    }
                }
            }
            if let (Some(unstick), Some(pose)) = (&config.unstick, pose) {
                recovery = unstick.next(recovery, pose);
                if let Some(a) = unstick.command(&recovery)? {
                    action = a;
                }
            }
            robot.command(action)?;
            steps += 1;
            t_next += period;
            robot.wait_until(t_next)?;
        }
    })
}
