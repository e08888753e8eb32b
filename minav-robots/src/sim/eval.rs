//! Evaluation in the simulator, as the paper evaluates: seeded (start, goal) pairs, the
//! navigate loop from each start to the goal's photo, and the method's metrics over the episodes,
//! with ground truth the real robot lacks: whether an arrival was declared near the goal, and the
//! shortest-path time for STL.

use std::cell::Cell;
use std::rc::Rc;

use minav_core::loops::{NavigateConfig, encode_goal, navigate_until};
use minav_core::metrics::{self, EpisodeOutcome};
use minav_core::waypoints::WaypointConfig;
use minav_core::{
    Action, ArrivalTest, Encoder, Error, Observation, OfflineAgent, Pose2, Result, RgbImage, Robot, SimilarityArrival,
    VelocityLimits,
};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use super::{SimConfig, SimRobot};
use crate::safety::{SafetyConfig, SafetyLayer};

/// What an evaluation runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Episodes (start, goal pairs). Default 200: a success rate near 35% then has a standard
    /// error of about 3.4 points (50 pairs: 6.7, and one seed's 50 can be easier than most).
    pub episodes: u32,
    /// Seed of the pairs. Default 0.
    pub seed: u64,
    /// Shortest collision-free path from start to goal, at least this long, metres. Default 1.
    pub min_path_m: f64,
    /// ... and at most this long, metres. Default 6.
    pub max_path_m: f64,
    /// Start and goal keep this clearance beyond the robot's radius from walls, metres.
    /// Default 0.1.
    pub clearance_m: f64,
    /// An arrival declared within this distance of the goal position is a success, metres.
    /// Default 0.5 (given).
    pub success_radius_m: f64,
    /// The navigate loop: step limit (default 300), action rate, arrival threshold.
    pub navigate: NavigateConfig,
    /// The safety layer around the simulated robot.
    pub safety: SafetyConfig,
    /// Waypoints along the exploration's routes for the policy on the way to a far goal
    /// ([`minav_core::waypoints`]): applied by whoever builds the evaluation's agents (the
    /// `evaluate` and `quickstart` examples wrap theirs in
    /// [`Guided`](minav_core::waypoints::Guided) on a localized dataset). Default: none. In TOML,
    /// an empty `[waypoints]` table selects its defaults, `waypoints = false` switches it off.
    #[serde(skip_serializing_if = "Option::is_none", deserialize_with = "minav_core::switch::table")]
    pub waypoints: Option<WaypointConfig>,
    /// How the live views and goal photos are encoded: as the dataset's recording stored its
    /// frames (through its JPEG codec, [`JpegRoundTrip`](minav_core::JpegRoundTrip); the
    /// default) or as rendered. Applied, like `waypoints`, by whoever builds the evaluation's
    /// encoders (the `evaluate` and `quickstart` examples); the harness encodes what it is given.
    pub live_images: LiveImages,
}

/// How an evaluation encodes the images it renders ([`EvalConfig::live_images`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LiveImages {
    /// Through the codec the recording stored its frames with, so that a view's features are
    /// those of a recorded frame of it (on the simulator's 64x64 frames at JPEG quality 90, a
    /// view looked up in the exploration lands 0.09 m rms from where it was taken this way and
    /// 0.32 m as rendered; docs/results.md, "Live images as the recording stored them").
    #[default]
    AsStored,
    /// As rendered, with no codec between the camera and the encoder.
    AsTaken,
}

impl LiveImages {
    /// The codec live images go through, given the one the recording stored its frames with:
    /// that one [`AsStored`](Self::AsStored), none [`AsTaken`](Self::AsTaken).
    pub fn codec(self, stored: Option<minav_core::processed::FrameCodec>) -> Option<minav_core::processed::FrameCodec> {
        match self {
            Self::AsStored => stored,
            Self::AsTaken => None,
        }
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            episodes: 200,
            seed: 0,
            min_path_m: 1.0,
            max_path_m: 6.0,
            clearance_m: 0.1,
            success_radius_m: 0.5,
            navigate: NavigateConfig::default(),
            safety: SafetyConfig::default(),
            waypoints: None,
            live_images: LiveImages::AsStored,
        }
    }
}

impl EvalConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(Error::config("episodes", self.episodes, "must be >= 1"));
        }
        if !(self.min_path_m.is_finite() && self.min_path_m >= 0.0) {
            return Err(Error::config("min_path_m", self.min_path_m, "must be finite and >= 0"));
        }
        if !(self.max_path_m.is_finite() && self.max_path_m > self.min_path_m) {
            return Err(Error::config("max_path_m", self.max_path_m, "must be finite and > min_path_m"));
        }
        if !(self.clearance_m.is_finite() && self.clearance_m >= 0.0) {
            return Err(Error::config("clearance_m", self.clearance_m, "must be finite and >= 0"));
        }
        if !(self.success_radius_m.is_finite() && self.success_radius_m > 0.0) {
            return Err(Error::config("success_radius_m", self.success_radius_m, "must be finite and > 0"));
        }
        self.navigate.validate()?;
        if let Some(w) = &self.waypoints {
            w.validate()?;
        }
        self.safety.validate()
    }
}

/// One evaluation task: drive from `start` to the place the photo at `goal` was taken.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalPair {
    /// The start pose.
    pub start: Pose2,
    /// The pose the goal photo is taken at.
    pub goal: Pose2,
    /// The shortest collision-free path length between them, metres.
    pub shortest_path_m: f64,
}

/// Draws `config.episodes` seeded pairs in `sim`'s layout whose shortest path lies in
/// `[min_path_m, max_path_m]`. The same seed and layout give the same pairs.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad config, or if no pair in the path range turns up after a
/// large number of draws (the layout is too small for the range, or disconnected).
pub fn sample_pairs(sim: &SimRobot, config: &EvalConfig) -> Result<Vec<EvalPair>> {
    config.validate()?;
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(config.seed);
    let mut pairs = Vec::with_capacity(config.episodes as usize);
    let max_draws = 1000 * u64::from(config.episodes);
    let mut draws = 0u64;
    while pairs.len() < config.episodes as usize {
        draws += 1;
        if draws > max_draws {
            return Err(Error::config(
                "min_path_m/max_path_m",
                format!("{}..{}", config.min_path_m, config.max_path_m),
                format!(
                    "found only {} of {} start/goal pairs with a shortest path in this range in layout {} \
                     after {max_draws} draws",
                    pairs.len(),
                    config.episodes,
                    sim.config().layout
                ),
            ));
        }
        let start = sim.random_free_pose(&mut rng, config.clearance_m);
        let goal = sim.random_free_pose(&mut rng, config.clearance_m);
        if let Some(l) = sim.shortest_path_m(&start, &goal)
            && (config.min_path_m..=config.max_path_m).contains(&l)
        {
            pairs.push(EvalPair { start, goal, shortest_path_m: l });
        }
    }
    Ok(pairs)
}

/// How an evaluation episode ended. An episode that timed out is one of the last four, the
/// first that applies in their order here: they tell a policy that drives into walls from one
/// that stops short or wanders.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Ending {
    /// Arrival declared within the success radius.
    Success,
    /// Arrival declared outside the success radius.
    FalseArrival,
    /// Timed out after passing within the success radius of the goal at some step: the
    /// similarity stayed below delta_done there (heading, the four-frame average), or the policy
    /// drove on.
    PassedGoal,
    /// Timed out within [`BLOCKED_MARGIN_M`] beyond the safety layer's stop distance of a wall or
    /// pillar: the layer was refusing the policy's translation.
    Blocked,
    /// Timed out in the open, having moved less than [`STALL_M`] in its last [`STALL_S`] seconds.
    Stalled,
    /// Timed out in the open, still moving.
    Wandered,
}

impl Ending {
    /// Every ending, in the order they are checked.
    pub const ALL: [Ending; 6] =
        [Ending::Success, Ending::FalseArrival, Ending::PassedGoal, Ending::Blocked, Ending::Stalled, Ending::Wandered];

    /// Its name in reports (as serialised).
    pub fn as_str(self) -> &'static str {
        match self {
            Ending::Success => "success",
            Ending::FalseArrival => "false-arrival",
            Ending::PassedGoal => "passed-goal",
            Ending::Blocked => "blocked",
            Ending::Stalled => "stalled",
            Ending::Wandered => "wandered",
        }
    }
}

/// An episode that times out this far (metres) beyond the stop distance of an obstacle, or
/// nearer, ended [`Ending::Blocked`].
pub const BLOCKED_MARGIN_M: f64 = 0.05;
/// The window (seconds) and distance (metres) of [`Ending::Stalled`].
pub const STALL_S: f64 = 10.0;
/// See [`STALL_S`].
pub const STALL_M: f64 = 0.25;

/// How an episode ended, from its outcome, the pose at every observation (`path`, at
/// `config.navigate.action_rate_hz`; non-empty), the goal pose, and the distance from the last
/// pose to the nearest obstacle.
pub fn ending(
    success: bool,
    declared_arrival: bool,
    path: &[Pose2],
    goal: &Pose2,
    clearance_m: f64,
    config: &EvalConfig,
) -> Ending {
    if declared_arrival {
        return if success { Ending::Success } else { Ending::FalseArrival };
    }
    let Some(end) = path.last() else { return Ending::Wandered };
    if path.iter().any(|p| p.distance(goal) <= config.success_radius_m) {
        return Ending::PassedGoal;
    }
    if clearance_m < f64::from(config.safety.stop_distance_m) + BLOCKED_MARGIN_M {
        return Ending::Blocked;
    }
    let window = (STALL_S * config.navigate.action_rate_hz).round() as usize;
    match path.len().checked_sub(window + 1) {
        Some(i) if path[i].distance(end) < STALL_M => Ending::Stalled,
        _ => Ending::Wandered,
    }
}

/// One evaluation episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeReport {
    /// The task.
    pub pair: EvalPair,
    /// How it ended.
    pub ending: Ending,
    /// The metrics' view of the episode (success, declared arrival, T_i, T*_i).
    pub outcome: EpisodeOutcome,
    /// Actions taken.
    pub steps: u32,
    /// Distance from the final position to the goal position, metres.
    pub final_distance_m: f64,
    /// S(s_t, g) at the last observation.
    pub final_similarity: f32,
    /// The ground-truth pose at every observation.
    pub path: Vec<Pose2>,
}

/// The metrics over an evaluation's episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Episodes run.
    pub episodes: usize,
    /// Fraction of episodes with an arrival declared within the success radius.
    pub success_rate: f64,
    /// Fraction of episodes with an arrival declared outside it.
    pub false_arrival_rate: f64,
    /// Mean completion time T_i, seconds (the step limit's time on failure).
    pub mean_time_s: f64,
    /// Success weighted by time (minav's definition, see [`metrics::stl`]).
    pub stl: f64,
    /// How the episodes that timed out ended.
    pub timeouts: Timeouts,
}

/// Counts of the episodes that timed out, by [`Ending`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Timeouts {
    /// [`Ending::PassedGoal`].
    pub passed_goal: usize,
    /// [`Ending::Blocked`].
    pub blocked: usize,
    /// [`Ending::Stalled`].
    pub stalled: usize,
    /// [`Ending::Wandered`].
    pub wandered: usize,
}

impl Timeouts {
    /// The counts over `endings`.
    pub fn of(endings: impl IntoIterator<Item = Ending>) -> Self {
        let mut t = Self::default();
        for e in endings {
            match e {
                Ending::Success | Ending::FalseArrival => {}
                Ending::PassedGoal => t.passed_goal += 1,
                Ending::Blocked => t.blocked += 1,
                Ending::Stalled => t.stalled += 1,
                Ending::Wandered => t.wandered += 1,
            }
        }
        t
    }

    /// All four together.
    pub fn total(&self) -> usize {
        self.passed_goal + self.blocked + self.stalled + self.wandered
    }
}

impl std::fmt::Display for Timeouts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} timed out: {} passed the goal, {} blocked at an obstacle, {} stalled, {} wandering",
            self.total(),
            self.passed_goal,
            self.blocked,
            self.stalled,
            self.wandered
        )
    }
}

impl EvalSummary {
    /// The metrics over `episodes`.
    pub fn of(episodes: &[EpisodeReport]) -> Self {
        Self::of_refs(&episodes.iter().collect::<Vec<_>>())
    }

    fn of_refs(episodes: &[&EpisodeReport]) -> Self {
        let outcomes: Vec<EpisodeOutcome> = episodes.iter().map(|e| e.outcome).collect();
        Self {
            episodes: outcomes.len(),
            success_rate: metrics::success_rate(&outcomes),
            false_arrival_rate: metrics::false_arrival_rate(&outcomes),
            mean_time_s: metrics::mean_time_s(&outcomes),
            stl: metrics::stl(&outcomes),
            timeouts: Timeouts::of(episodes.iter().map(|e| e.ending)),
        }
    }
}

/// The width (metres of shortest path) of the bands in evaluation reports.
pub const DISTANCE_BAND_M: f64 = 1.0;

/// The episodes whose task's shortest path lies in `[from_m, to_m)`, and their metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DistanceBand {
    /// The band's shortest shortest path, metres (inclusive).
    pub from_m: f64,
    /// Its end, metres (exclusive).
    pub to_m: f64,
    /// The metrics over its episodes.
    pub summary: EvalSummary,
}

/// The metrics per band of the tasks' shortest-path length, bands `width_m` wide from 0 m
/// (`[0, w)`, `[w, 2w)`, ...), in order; bands without episodes are left out. Near and far
/// goals fail differently (on the simulator far goals time out far more often), which one rate
/// over all distances hides.
///
/// # Errors
///
/// [`Error::InvalidConfig`] unless `width_m` is finite and > 0.
pub fn by_distance(episodes: &[EpisodeReport], width_m: f64) -> Result<Vec<DistanceBand>> {
    if !(width_m.is_finite() && width_m > 0.0) {
        return Err(Error::config("width_m", width_m, "must be finite and > 0"));
    }
    let mut bands = std::collections::BTreeMap::<u64, Vec<&EpisodeReport>>::new();
    for e in episodes {
        // Shortest paths are finite and >= 0 by construction; a negative one would join band 0.
        let k = (e.pair.shortest_path_m / width_m).floor().max(0.0) as u64;
        bands.entry(k).or_default().push(e);
    }
    Ok(bands
        .into_iter()
        .map(|(k, eps)| DistanceBand {
            from_m: k as f64 * width_m,
            to_m: (k + 1) as f64 * width_m,
            summary: EvalSummary::of_refs(&eps),
        })
        .collect())
}

/// The simulated robot behind its safety layer, keeping the ground-truth pose at every
/// observation (and, with [`TrueTrail::publishing`], setting it in a shared cell as it goes):
/// the robot's own observations carry its odometry, which drifts from the truth when
/// `SimConfig::odometry_drift` is set, while a report's path is the truth and a diagnostic
/// (the pose oracle) may act on it.
pub struct TrueTrail {
    robot: SafetyLayer<SimRobot>,
    trail: Vec<Pose2>,
    publish: Option<Rc<Cell<Pose2>>>,
}

impl TrueTrail {
    /// `robot`, with an empty trail.
    pub fn new(robot: SafetyLayer<SimRobot>) -> Self {
        Self { robot, trail: Vec::new(), publish: None }
    }

    /// Also sets the true pose in `cell` at every observation, for an encoder or agent that
    /// reads it.
    pub fn publishing(self, cell: Rc<Cell<Pose2>>) -> Self {
        Self { publish: Some(cell), ..self }
    }

    /// The robot behind its safety layer.
    pub fn inner(&self) -> &SafetyLayer<SimRobot> {
        &self.robot
    }

    /// The true pose at every observation so far.
    pub fn trail(&self) -> &[Pose2] {
        &self.trail
    }

    /// The robot and the trail.
    pub fn into_parts(self) -> (SafetyLayer<SimRobot>, Vec<Pose2>) {
        (self.robot, self.trail)
    }
}

impl Robot for TrueTrail {
    fn observe(&mut self) -> Result<Observation> {
        let obs = self.robot.observe()?;
        let pose = self.robot.inner().true_pose();
        if let Some(cell) = &self.publish {
            cell.set(pose);
        }
        self.trail.push(pose);
        Ok(obs)
    }
    fn command(&mut self, action: Action) -> Result<Action> {
        self.robot.command(action)
    }
    fn stop(&mut self) -> Result<()> {
        self.robot.stop()
    }
    fn limits(&self) -> VelocityLimits {
        self.robot.limits()
    }
    fn start(&mut self) -> Result<()> {
        self.robot.start()
    }
    fn shutdown(&mut self) -> Result<()> {
        self.robot.shutdown()
    }
    fn now_s(&self) -> f64 {
        self.robot.now_s()
    }
    fn wait_until(&mut self, t_s: f64) -> Result<()> {
        self.robot.wait_until(t_s)
    }
    fn name(&self) -> String {
        self.robot.name()
    }
}

/// Runs `agent` from each pair's start to its goal photo, in a fresh simulator built from
/// `sim_config` behind a [`SafetyLayer`], encoding frames and goal with `encoder`.
/// `progress(done, total)` is called after each episode.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a bad config or a pair whose poses are inside walls, and any error
/// of the simulator, encoder or agent.
pub fn evaluate(
    sim_config: &SimConfig,
    pairs: &[EvalPair],
    encoder: &mut dyn Encoder,
    agent: &dyn OfflineAgent,
    config: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<EpisodeReport>> {
    let arrival = SimilarityArrival { delta_done: config.navigate.reward.delta_done };
    evaluate_until(sim_config, pairs, encoder, agent, &arrival, config, progress)
}

/// As [`evaluate`], with arrival declared by `arrival` instead of the similarity threshold
/// (`config.navigate.reward.delta_done` is then unused; success still needs the arrival within
/// `success_radius_m`).
///
/// # Errors
///
/// As [`evaluate`], and any error of the arrival test.
pub fn evaluate_until(
    sim_config: &SimConfig,
    pairs: &[EvalPair],
    encoder: &mut dyn Encoder,
    agent: &dyn OfflineAgent,
    arrival: &dyn ArrivalTest,
    config: &EvalConfig,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Vec<EpisodeReport>> {
    config.validate()?;
    let mut episodes = Vec::with_capacity(pairs.len());
    for (i, pair) in pairs.iter().enumerate() {
        episodes.push(run_episode(sim_config, pair, encoder, agent, arrival, config)?);
        progress(i + 1, pairs.len());
    }
    Ok(episodes)
}

/// One evaluation worker's own encoder and agent: [`evaluate_parallel`] builds one per thread.
pub type EvalWorker = (Box<dyn Encoder>, Box<dyn OfflineAgent>);

/// As [`evaluate_until`], with the episodes shared among `threads` threads (0: one per core,
/// never more than there are pairs). Each thread builds its own encoder and agent with
/// `make_worker` and takes the next episode not yet taken; the arrival test is shared.
///
/// Episodes are independent (each in a fresh simulator), so the reports are those of
/// [`evaluate_until`] in the pairs' order, to the byte, at any thread count, provided the
/// encoder's and agent's outputs do not depend on what they saw before (true of every
/// encoder and agent in minav). `progress(done, total)` is called after each episode, from the
/// thread that ran it. On an error the other threads stop after their current episode, and
/// the error of the earliest failed pair is returned.
///
/// # Errors
///
/// As [`evaluate_until`], and any error of `make_worker`.
pub fn evaluate_parallel(
    sim_config: &SimConfig,
    pairs: &[EvalPair],
    make_worker: &(dyn Fn() -> Result<EvalWorker> + Sync),
    arrival: &(dyn ArrivalTest + Sync),
    config: &EvalConfig,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<EpisodeReport>> {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

    config.validate()?;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    let threads = if threads == 0 { cores } else { threads }.min(pairs.len()).max(1);
    if threads == 1 {
        let (mut encoder, agent) = make_worker()?;
        return evaluate_until(sim_config, pairs, &mut *encoder, &*agent, arrival, config, &mut |i, n| progress(i, n));
    }
    let (next, done, failed) = (AtomicUsize::new(0), AtomicUsize::new(0), AtomicBool::new(false));
    let results: Mutex<Vec<Option<Result<EpisodeReport>>>> = Mutex::new((0..pairs.len()).map(|_| None).collect());
    let worker_error: Mutex<Option<Error>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                let (mut encoder, agent) = match make_worker() {
                    Ok(w) => w,
                    Err(e) => {
                        failed.store(true, Ordering::SeqCst);
                        worker_error.lock().unwrap_or_else(std::sync::PoisonError::into_inner).get_or_insert(e);
                        return;
                    }
                };
                while !failed.load(Ordering::SeqCst) {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(pair) = pairs.get(i) else { break };
                    let report = run_episode(sim_config, pair, &mut *encoder, &*agent, arrival, config);
                    if report.is_err() {
                        failed.store(true, Ordering::SeqCst);
                    }
                    results.lock().unwrap_or_else(std::sync::PoisonError::into_inner)[i] = Some(report);
                    progress(done.fetch_add(1, Ordering::SeqCst) + 1, pairs.len());
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner);
    // The earliest failed pair's error, else a worker's, else every report in order.
    let mut episodes = Vec::with_capacity(pairs.len());
    let mut missing = false;
    for r in results {
        match r {
            Some(Ok(e)) => episodes.push(e),
            Some(Err(e)) => return Err(e),
            None => missing = true,
        }
    }
    if let Some(e) = worker_error.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner) {
        return Err(e);
    }
    if missing {
        return Err(Error::config("threads", threads, "an evaluation thread stopped before its episodes were run"));
    }
    Ok(episodes)
}

/// One episode: a fresh simulator at the pair's start, driven towards its goal's photo.
fn run_episode(
    sim_config: &SimConfig,
    pair: &EvalPair,
    encoder: &mut dyn Encoder,
    agent: &dyn OfflineAgent,
    arrival: &dyn ArrivalTest,
    config: &EvalConfig,
) -> Result<EpisodeReport> {
    let mut sim = SimRobot::new(sim_config.clone())?;
    let goal_image = sim.render(&pair.goal);
    let goal = encode_goal(encoder, &goal_image)?;
    sim.set_pose(pair.start)?;
    let top_speed = sim.config().limits.top_speed_mps();
    let mut robot = TrueTrail::new(SafetyLayer::new(sim, config.safety)?);
    let out = navigate_until(&mut robot, encoder, agent, &goal, arrival, &config.navigate)?;
    let (robot, trail) = robot.into_parts();
    let end = robot.inner().true_pose();
    let final_distance_m = end.distance(&pair.goal);
    let success = out.declared_arrival && final_distance_m <= config.success_radius_m;
    let clearance = f64::from(robot.inner().scan_at(&end).nearest());
    let outcome = EpisodeOutcome {
        success,
        declared_arrival: out.declared_arrival,
        time_s: metrics::completion_time_s(
            u64::from(out.steps),
            success,
            u64::from(config.navigate.max_steps),
            config.navigate.action_rate_hz,
        ),
        shortest_time_s: pair.shortest_path_m / top_speed,
    };
    Ok(EpisodeReport {
        pair: *pair,
        ending: ending(success, out.declared_arrival, &out.path, &pair.goal, clearance, config),
        outcome,
        steps: out.steps,
        final_distance_m,
        final_similarity: out.final_similarity,
        path: trail,
    })
}

/// The evaluation as a Markdown report: the summary table, the bands of [`by_distance`], then
/// one row per episode. `arrival` describes the arrival test ([`ArrivalTest::describe`]).
pub fn report_markdown(
    title: &str,
    summary: &EvalSummary,
    bands: &[DistanceBand],
    episodes: &[EpisodeReport],
    config: &EvalConfig,
    arrival: &str,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# {title}\n");
    let _ = writeln!(s, "| episodes | success rate | false-arrival rate | mean time (s) | STL |");
    let _ = writeln!(s, "|---:|---:|---:|---:|---:|");
    let _ = writeln!(
        s,
        "| {} | {:.1}% | {:.1}% | {:.1} | {:.3} |\n",
        summary.episodes,
        100.0 * summary.success_rate,
        100.0 * summary.false_arrival_rate,
        summary.mean_time_s,
        summary.stl
    );
    let _ = writeln!(s, "Of the {} episodes, {}.\n", summary.episodes, summary.timeouts);
    let _ = writeln!(s, "| shortest path (m) | episodes | success rate | false-arrival rate | timed out |");
    let _ = writeln!(s, "|---|---:|---:|---:|---:|");
    for band in bands {
        let b = &band.summary;
        let _ = writeln!(
            s,
            "| {:.0}-{:.0} | {} | {:.1}% | {:.1}% | {} |",
            band.from_m,
            band.to_m,
            b.episodes,
            100.0 * b.success_rate,
            100.0 * b.false_arrival_rate,
            b.timeouts.total()
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "Success: arrival declared ({arrival}) within {} m of the goal. Time: steps / {} Hz, {} steps ({} s) \
         on failure. STL: (1/N) sum S_i T*_i / max(T_i, T*_i), T*_i = shortest path / top speed \
         (minav's definition).\n",
        config.success_radius_m,
        config.navigate.action_rate_hz,
        config.navigate.max_steps,
        f64::from(config.navigate.max_steps) / config.navigate.action_rate_hz,
    );
    let _ = writeln!(
        s,
        "| # | start (x, y, yaw) | goal (x, y, yaw) | shortest path (m) | result | steps | final distance (m) | final S |"
    );
    let _ = writeln!(s, "|---:|---|---|---:|---|---:|---:|---:|");
    for (i, e) in episodes.iter().enumerate() {
        let result = match e.ending {
            Ending::Success => "success",
            Ending::FalseArrival => "false arrival",
            Ending::PassedGoal => "timeout, passed the goal",
            Ending::Blocked => "timeout, blocked",
            Ending::Stalled => "timeout, stalled",
            Ending::Wandered => "timeout, wandering",
        };
        let p = |q: &Pose2| format!("{:.2}, {:.2}, {:.2}", q.x, q.y, q.yaw);
        let _ = writeln!(
            s,
            "| {i} | {} | {} | {:.2} | {result} | {} | {:.2} | {:.3} |",
            p(&e.pair.start),
            p(&e.pair.goal),
            e.pair.shortest_path_m,
            e.steps,
            e.final_distance_m,
            e.final_similarity
        );
    }
    s
}

/// A top-down map of `sim`'s layout, `px_per_m` pixels per metre (north up), with each episode's
/// driven path (green: success, orange: false arrival, red: timeout), its start (a blue square)
/// and its goal (a ring in the path's colour).
pub fn render_map(sim: &SimRobot, episodes: &[EpisodeReport], px_per_m: f64) -> Result<RgbImage> {
    let grid = sim.grid();
    let (ex, ey) = grid.extent();
    if !(px_per_m.is_finite() && px_per_m > 0.0) {
        return Err(Error::config("px_per_m", px_per_m, "must be finite and > 0"));
    }
    let (w, h) = ((ex * px_per_m).ceil().max(1.0) as u32, (ey * px_per_m).ceil().max(1.0) as u32);
    let mut canvas = Canvas { w, h, data: vec![0; (w * h * 3) as usize], px_per_m, height_m: ey };
    let (rows, cols) = (grid.layout().rows() as i64, grid.layout().cols() as i64);
    for py in 0..h {
        for px in 0..w {
            let (x, y) = ((f64::from(px) + 0.5) / px_per_m, ey - (f64::from(py) + 0.5) / px_per_m);
            let (r, c) = grid.cell_of(x, y);
            let wall = r >= rows || c >= cols || grid.layout().is_wall_i(r, c);
            canvas.set(px as i64, py as i64, if wall { [60, 60, 60] } else { [245, 245, 240] });
        }
    }
    for e in episodes {
        let colour = match (e.outcome.success, e.outcome.declared_arrival) {
            (true, _) => [30, 150, 60],
            (false, true) => [230, 140, 20],
            (false, false) => [200, 40, 40],
        };
        for seg in e.path.windows(2) {
            canvas.line((seg[0].x, seg[0].y), (seg[1].x, seg[1].y), colour);
        }
        canvas.square((e.pair.start.x, e.pair.start.y), 3, [40, 80, 220]);
        canvas.ring((e.pair.goal.x, e.pair.goal.y), 5.0, colour);
    }
    RgbImage::new(w, h, canvas.data)
}

struct Canvas {
    w: u32,
    h: u32,
    data: Vec<u8>,
    px_per_m: f64,
    height_m: f64,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if x >= 0 && y >= 0 && x < i64::from(self.w) && y < i64::from(self.h) {
            let i = 3 * (y as usize * self.w as usize + x as usize);
            self.data[i..i + 3].copy_from_slice(&rgb);
        }
    }

    fn to_px(&self, (x, y): (f64, f64)) -> (f64, f64) {
        (x * self.px_per_m, (self.height_m - y) * self.px_per_m)
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), rgb: [u8; 3]) {
        let (a, b) = (self.to_px(a), self.to_px(b));
        let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.set((a.0 + t * (b.0 - a.0)).floor() as i64, (a.1 + t * (b.1 - a.1)).floor() as i64, rgb);
        }
    }

    fn square(&mut self, c: (f64, f64), half: i64, rgb: [u8; 3]) {
        let (cx, cy) = self.to_px(c);
        let (cx, cy) = (cx.floor() as i64, cy.floor() as i64);
        for dy in -half..=half {
            for dx in -half..=half {
                self.set(cx + dx, cy + dy, rgb);
            }
        }
    }

    fn ring(&mut self, c: (f64, f64), radius_px: f64, rgb: [u8; 3]) {
        let (cx, cy) = self.to_px(c);
        let steps = (radius_px * 8.0).ceil() as usize;
        for k in 0..steps {
            let a = std::f64::consts::TAU * k as f64 / steps as f64;
            self.set((cx + radius_px * a.cos()).floor() as i64, (cy + radius_px * a.sin()).floor() as i64, rgb);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::{Action, Batch, Metrics};

    /// Drives straight at full speed, whatever it sees.
    struct Forward;

    impl OfflineAgent for Forward {
        fn update(&mut self, _: &Batch, _: &mut dyn rand::Rng) -> Result<Metrics> {
            Ok(Metrics::new())
        }
        fn act(&self, _: &[f32], _: &[f32]) -> Result<Action> {
            Action::new(1.0, 0.0, 0.0)
        }
        fn save(&self, _: &std::path::Path) -> Result<()> {
            Ok(())
        }
        fn load(&mut self, _: &std::path::Path) -> Result<()> {
            Ok(())
        }
        fn steps(&self) -> u64 {
            0
        }
    }

    /// Grey levels at 4x4: enough to tell views apart, a stand-in for a real encoder.
    struct Tiny;

    impl Encoder for Tiny {
        fn dim(&self) -> usize {
            16
        }
        fn encode(&mut self, images: &[RgbImage]) -> Result<ndarray::Array2<f32>> {
            let mut out = ndarray::Array2::zeros((images.len(), 16));
            for (i, img) in images.iter().enumerate() {
                for k in 0..16u32 {
                    let (x, y) = ((k % 4) * img.width() / 4, (k / 4) * img.height() / 4);
                    let p = img.pixel(x, y);
                    out[[i, k as usize]] = f32::from(p[0]) + f32::from(p[1]) + f32::from(p[2]) + 1.0;
                }
            }
            Ok(out)
        }
        fn identity(&self) -> String {
            "tiny".into()
        }
    }

    fn sim() -> SimConfig {
        SimConfig {
            camera: crate::sim::CameraConfig { width: 32, height: 32, ..Default::default() },
            ..Default::default()
        }
    }

    #[test]
    fn pairs_are_seeded_and_within_the_path_range() {
        let s = SimRobot::new(sim()).unwrap();
        let cfg = EvalConfig { episodes: 20, seed: 3, min_path_m: 1.5, max_path_m: 3.0, ..EvalConfig::default() };
        let a = sample_pairs(&s, &cfg).unwrap();
        assert_eq!(a, sample_pairs(&s, &cfg).unwrap());
        assert_ne!(a, sample_pairs(&s, &EvalConfig { seed: 4, ..cfg }).unwrap());
        for p in &a {
            assert!((1.5..=3.0).contains(&p.shortest_path_m));
            assert_eq!(s.shortest_path_m(&p.start, &p.goal), Some(p.shortest_path_m));
        }
    }

    /// Acts as [`Forward`] until its `n`-th call, then fails.
    struct FailsAfter(std::sync::atomic::AtomicUsize);

    impl OfflineAgent for FailsAfter {
        fn update(&mut self, _: &Batch, _: &mut dyn rand::Rng) -> Result<Metrics> {
            Ok(Metrics::new())
        }
        fn act(&self, _: &[f32], _: &[f32]) -> Result<Action> {
            if self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst) == 0 {
                return Err(Error::config("agent", "FailsAfter", "out of actions"));
            }
            Action::new(1.0, 0.0, 0.0)
        }
        fn save(&self, _: &std::path::Path) -> Result<()> {
            Ok(())
        }
        fn load(&mut self, _: &std::path::Path) -> Result<()> {
            Ok(())
        }
        fn steps(&self) -> u64 {
            0
        }
    }

    /// Shared among threads, the episodes are those of one thread, in the pairs' order.
    #[test]
    fn parallel_evaluation_gives_the_sequential_reports_at_any_thread_count() {
        let s = SimRobot::new(sim()).unwrap();
        let navigate = NavigateConfig { max_steps: 25, ..NavigateConfig::default() };
        let cfg = EvalConfig { episodes: 7, seed: 5, navigate, ..EvalConfig::default() };
        let pairs = sample_pairs(&s, &cfg).unwrap();
        let arrival = SimilarityArrival { delta_done: 0.99 };
        let sequential = evaluate_until(&sim(), &pairs, &mut Tiny, &Forward, &arrival, &cfg, &mut |_, _| {}).unwrap();
        let make = || -> Result<EvalWorker> { Ok((Box::new(Tiny), Box::new(Forward))) };
        for threads in [1, 2, 3, 16] {
            let calls = std::sync::atomic::AtomicUsize::new(0);
            let progress = |_: usize, n: usize| {
                assert_eq!(n, pairs.len());
                calls.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            };
            let parallel = evaluate_parallel(&sim(), &pairs, &make, &arrival, &cfg, threads, &progress).unwrap();
            assert_eq!(parallel, sequential, "{threads} threads");
            assert_eq!(calls.into_inner(), pairs.len());
        }
    }

    /// A worker that cannot be built, or an episode that fails, fails the evaluation.
    #[test]
    fn parallel_evaluation_returns_the_errors_of_workers_and_episodes() {
        let s = SimRobot::new(sim()).unwrap();
        let navigate = NavigateConfig { max_steps: 10, ..NavigateConfig::default() };
        let cfg = EvalConfig { episodes: 4, navigate, ..EvalConfig::default() };
        let pairs = sample_pairs(&s, &cfg).unwrap();
        let arrival = SimilarityArrival { delta_done: 0.99 };
        let unbuilt = || -> Result<EvalWorker> { Err(Error::config("encoder", "none", "no weights")) };
        for threads in [1, 2] {
            let err = evaluate_parallel(&sim(), &pairs, &unbuilt, &arrival, &cfg, threads, &|_, _| {}).unwrap_err();
            assert!(err.to_string().contains("no weights"), "{err}");
            // Each worker's agent runs out of actions within its first episode.
            let failing = || -> Result<EvalWorker> {
                Ok((Box::new(Tiny), Box::new(FailsAfter(std::sync::atomic::AtomicUsize::new(3)))))
            };
            let err = evaluate_parallel(&sim(), &pairs, &failing, &arrival, &cfg, threads, &|_, _| {}).unwrap_err();
            assert!(err.to_string().contains("out of actions"), "{err}");
        }
    }

    #[test]
    fn the_reported_path_is_the_truth_when_odometry_drifts() {
        let s = SimRobot::new(sim()).unwrap();
        let pairs = sample_pairs(&s, &EvalConfig { episodes: 2, ..EvalConfig::default() }).unwrap();
        // A test no view passes here, so that each robot drives its 30 steps.
        let navigate = NavigateConfig {
            max_steps: 30,
            reward: minav_core::RewardConfig { delta_done: 1.0 },
            ..NavigateConfig::default()
        };
        let cfg = EvalConfig { navigate, ..EvalConfig::default() };
        let drifting = SimConfig { odometry_drift: 0.3, ..sim() };
        let eps = evaluate(&drifting, &pairs, &mut Tiny, &Forward, &cfg, &mut |_, _| {}).unwrap();
        let exact = evaluate(&sim(), &pairs, &mut Tiny, &Forward, &cfg, &mut |_, _| {}).unwrap();
        for ((e, x), p) in eps.iter().zip(&exact).zip(&pairs) {
            // Images and the safety layer do not see odometry: the same drive, the same truth.
            assert_eq!(e.path, x.path);
            assert_eq!(e.path[0], p.start);
            assert!((e.path.last().unwrap().distance(&p.goal) - e.final_distance_m).abs() < 1e-12);
        }
        let moved = |e: &EpisodeReport| e.path.iter().zip(&e.path[1..]).any(|(a, b)| a.distance(b) > 1e-3);
        assert!(eps.iter().any(moved), "a robot that moved, so that odometry could drift");
    }

    #[test]
    fn an_impossible_path_range_is_an_error_not_a_hang() {
        let s = SimRobot::new(sim()).unwrap();
        let cfg = EvalConfig { episodes: 2, min_path_m: 500.0, max_path_m: 600.0, ..EvalConfig::default() };
        let e = sample_pairs(&s, &cfg).unwrap_err().to_string();
        assert!(e.contains("found only 0 of 2"), "{e}");
        assert!(EvalConfig { max_path_m: 0.5, ..EvalConfig::default() }.validate().is_err());
        assert!(EvalConfig { episodes: 0, ..EvalConfig::default() }.validate().is_err());
    }

    #[test]
    fn starting_on_the_goal_is_an_immediate_success_and_far_goals_time_out() {
        let s = SimRobot::new(sim()).unwrap();
        let p = sample_pairs(&s, &EvalConfig { episodes: 1, ..EvalConfig::default() }).unwrap()[0];
        let at_goal = EvalPair { start: p.goal, goal: p.goal, shortest_path_m: 0.0 };
        let cfg = EvalConfig {
            navigate: NavigateConfig { max_steps: 20, ..NavigateConfig::default() },
            ..EvalConfig::default()
        };
        let eps = evaluate(&sim(), &[at_goal, p], &mut Tiny, &Forward, &cfg, &mut |_, _| {}).unwrap();
        assert!(eps[0].outcome.success && eps[0].steps == 0 && eps[0].final_distance_m < 1e-9);
        assert!((eps[0].final_similarity - 1.0).abs() < 1e-6);
        // The second: the path starts at the start and the robot moved (or was stopped by a wall).
        assert_eq!(eps[1].path[0], p.start);
        let summary = EvalSummary::of(&eps);
        assert_eq!(summary.episodes, 2);
        assert_eq!(eps[0].ending, Ending::Success);
        let timed_out = eps.iter().filter(|e| !e.outcome.declared_arrival).count();
        assert_eq!(summary.timeouts.total(), timed_out);
        let expect_success = if eps[1].outcome.success { 1.0 } else { 0.5 };
        assert!((summary.success_rate - expect_success).abs() < 1e-12);
        if !eps[1].outcome.declared_arrival {
            assert_eq!(eps[1].steps, 20);
            assert!((eps[1].outcome.time_s - 4.0).abs() < 1e-12, "capped at 20 steps / 5 Hz");
        }
        let md = report_markdown("t", &summary, &by_distance(&eps, 1.0).unwrap(), &eps, &cfg, "similarity >= 0.8");
        assert_eq!(md.lines().filter(|l| l.starts_with("| 0 |") || l.starts_with("| 1 |")).count(), 2);
        assert!(md.contains("arrival declared (similarity >= 0.8) within 0.5 m"), "{md}");
    }

    #[test]
    fn endings_tell_passing_blocked_stalled_and_wandering_apart() {
        let cfg = EvalConfig::default(); // radius 0.5 m, stop distance 0.35 m, 5 Hz: a 50-step window
        let goal = Pose2 { x: 5.0, y: 5.0, yaw: 0.0 };
        let at = |x: f64| Pose2 { x, y: 5.0, yaw: 0.0 };
        // Driving from x = 1 towards the goal at 0.02 m a step for 150 steps: ends at x = 4.
        let approach: Vec<Pose2> = (0..=150).map(|i| at(1.0 + 0.02 * f64::from(i))).collect();
        let open = 2.0;
        assert_eq!(ending(true, true, &approach, &goal, open, &cfg), Ending::Success);
        assert_eq!(ending(false, true, &approach, &goal, 0.0, &cfg), Ending::FalseArrival);
        assert_eq!(ending(false, false, &approach, &goal, open, &cfg), Ending::Wandered);
        assert_eq!(ending(false, false, &approach, &goal, 0.39, &cfg), Ending::Blocked);
        assert_eq!(ending(false, false, &approach, &goal, 0.41, &cfg), Ending::Wandered);
        // Passing the goal counts first, even blocked afterwards.
        let mut passed = approach.clone();
        passed.extend((0..=100).map(|i| at(4.0 + 0.03 * f64::from(i))));
        assert!(passed.iter().any(|p| p.distance(&goal) <= 0.5));
        assert_eq!(ending(false, false, &passed, &goal, 0.1, &cfg), Ending::PassedGoal);
        // Standing still for the last 10 s (50 steps) in the open is a stall. After 30 steps
        // still, the pose 50 steps back is 20 steps of 0.02 m away: 0.4 m, so not yet; after
        // 40 it is 0.2 m: a stall.
        let still = |k: usize| {
            let mut p = approach.clone();
            p.extend(std::iter::repeat_n(at(4.0), k));
            ending(false, false, &p, &goal, open, &cfg)
        };
        assert_eq!((still(30), still(40), still(50)), (Ending::Wandered, Ending::Stalled, Ending::Stalled));
        // An episode shorter than the window is not a stall; an empty path is wandering.
        assert_eq!(ending(false, false, &[at(1.0); 10], &goal, open, &cfg), Ending::Wandered);
        assert_eq!(ending(false, false, &[], &goal, open, &cfg), Ending::Wandered);
        let t =
            Timeouts::of([Ending::Success, Ending::Blocked, Ending::Blocked, Ending::Stalled, Ending::FalseArrival]);
        assert_eq!((t.passed_goal, t.blocked, t.stalled, t.wandered, t.total()), (0, 2, 1, 0, 3));
        assert_eq!(t.to_string(), "3 timed out: 0 passed the goal, 2 blocked at an obstacle, 1 stalled, 0 wandering");
        let names: Vec<String> =
            Ending::ALL.iter().map(|e| serde_json::to_value(e).unwrap().as_str().unwrap().to_owned()).collect();
        assert_eq!(names, Ending::ALL.map(Ending::as_str));
    }

    fn episode_at(shortest_path_m: f64, success: bool, declared_arrival: bool) -> EpisodeReport {
        let pose = Pose2 { x: 1.0, y: 1.0, yaw: 0.0 };
        let ending = match (declared_arrival, success) {
            (true, true) => Ending::Success,
            (true, false) => Ending::FalseArrival,
            _ => Ending::Wandered,
        };
        EpisodeReport {
            pair: EvalPair { start: pose, goal: pose, shortest_path_m },
            ending,
            outcome: EpisodeOutcome { success, declared_arrival, time_s: 10.0, shortest_time_s: 5.0 },
            steps: 50,
            final_distance_m: 0.0,
            final_similarity: 0.5,
            path: vec![pose],
        }
    }

    #[test]
    fn episodes_band_by_shortest_path() {
        let eps = [episode_at(1.2, true, true), episode_at(4.5, false, false), episode_at(1.99, false, true)];
        let bands = by_distance(&eps, 1.0).unwrap();
        assert_eq!(bands.len(), 2, "empty bands are left out: {bands:?}");
        assert_eq!((bands[0].from_m, bands[0].to_m, bands[0].summary.episodes), (1.0, 2.0, 2));
        assert_eq!((bands[0].summary.success_rate, bands[0].summary.false_arrival_rate), (0.5, 0.5));
        assert_eq!((bands[1].from_m, bands[1].to_m, bands[1].summary.timeouts.total()), (4.0, 5.0, 1));
        for w in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(by_distance(&eps, w).is_err(), "width {w}");
        }
        assert!(by_distance(&[], 1.0).unwrap().is_empty());
        let md =
            report_markdown("t", &EvalSummary::of(&eps), &bands, &eps, &EvalConfig::default(), "similarity >= 0.8");
        assert!(md.contains("| 1-2 | 2 | 50.0% | 50.0% | 0 |"), "{md}");
        assert!(md.contains("| 4-5 | 1 | 0.0% | 0.0% | 1 |"), "{md}");
    }

    proptest::proptest! {
        /// The bands partition the episodes: each lies in its band, the bands are in order,
        /// and their episode-weighted rates are the overall ones.
        #[test]
        fn distance_bands_partition_the_episodes(
            tasks in proptest::collection::vec((0.0f64..9.0, proptest::bool::ANY, proptest::bool::ANY), 1..60),
            width in 0.25f64..3.0,
        ) {
            let eps: Vec<EpisodeReport> = tasks.iter().map(|&(l, s, d)| episode_at(l, s && d, d)).collect();
            let all = EvalSummary::of(&eps);
            let bands = by_distance(&eps, width).unwrap();
            proptest::prop_assert_eq!(bands.iter().map(|b| b.summary.episodes).sum::<usize>(), eps.len());
            proptest::prop_assert!(bands.windows(2).all(|w| w[0].to_m <= w[1].from_m));
            for e in &eps {
                let l = e.pair.shortest_path_m;
                proptest::prop_assert_eq!(bands.iter().filter(|b| b.from_m <= l && l < b.to_m).count(), 1);
            }
            let weighted = |f: fn(&EvalSummary) -> f64| {
                bands.iter().map(|b| f(&b.summary) * b.summary.episodes as f64).sum::<f64>() / eps.len() as f64
            };
            proptest::prop_assert!((weighted(|s| s.success_rate) - all.success_rate).abs() < 1e-12);
            proptest::prop_assert!((weighted(|s| s.false_arrival_rate) - all.false_arrival_rate).abs() < 1e-12);
            let timed_out: usize = bands.iter().map(|b| b.summary.timeouts.total()).sum();
            proptest::prop_assert_eq!(timed_out, all.timeouts.total());
        }
    }

    #[test]
    fn the_map_draws_walls_paths_and_goals() {
        let s = SimRobot::new(sim()).unwrap();
        let p = sample_pairs(&s, &EvalConfig { episodes: 1, ..EvalConfig::default() }).unwrap()[0];
        let ep = EpisodeReport {
            pair: p,
            ending: Ending::Success,
            outcome: EpisodeOutcome { success: true, declared_arrival: true, time_s: 1.0, shortest_time_s: 1.0 },
            steps: 1,
            final_distance_m: 0.0,
            final_similarity: 1.0,
            path: vec![p.start, p.goal],
        };
        let img = render_map(&s, &[ep], 20.0).unwrap();
        let (ex, ey) = s.grid().extent();
        assert_eq!((img.width(), img.height()), ((ex * 20.0).ceil() as u32, (ey * 20.0).ceil() as u32));
        assert_eq!(img.pixel(0, 0), [60, 60, 60], "the border is wall");
        let green = img.as_bytes().chunks_exact(3).filter(|p| *p == [30, 150, 60]).count();
        assert!(green as f64 > 0.8 * 20.0 * p.start.distance(&p.goal), "the path is drawn: {green} px");
        assert!(render_map(&s, &[], 0.0).is_err());
    }
}
