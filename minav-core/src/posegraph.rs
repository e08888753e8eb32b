//! Making a recording's poses one map: pose-graph optimisation over the robot's odometry and the
//! places its views show were visited more than once.
//!
//! A robot's odometry drifts with the distance walked, so a place recorded twice an hour apart
//! carries two poses metres apart, and the lookup ([`localize`](crate::localize)), the critic
//! on pose features and the waypoints, which all read the recorded poses, no longer work on one
//! map. This module corrects the poses before any of them reads them:
//!
//! - **Nodes**: every [`PoseGraphConfig::keyframe_every`]-th record (and the last).
//! - **Odometry edges** between consecutive nodes: the relative pose the odometry measured,
//!   with an error that grows with the distance travelled and the angle turned.
//! - **Loop closures** between nodes recorded at least [`PoseGraphConfig::min_gap_records`]
//!   apart, each node's nearest in embedding ([`propose_closures`]): the fraction
//!   [`PoseGraphConfig::closure_fraction`] of the best-matching pairs are taken to show one
//!   place. A closure costs nothing while the two poses lie within
//!   [`PoseGraphConfig::closure_radius_m`] and [`PoseGraphConfig::closure_heading_rad`] of each
//!   other (two views of one place are rarely taken at exactly one pose), so poses that already
//!   agree are left as they are.
//! - **A robust loss** on the closures (Cauchy), annealed from wide to narrow over
//!   [`PoseGraphConfig::robust_schedule`]: the wide rounds pull a drifted map together, the
//!   narrow ones stop trusting the closures the map then disagrees with, so a false match does
//!   not bend it.
//!
//! The records between two nodes keep their odometry relative to the nodes, the correction
//! blended from one node to the next ([`optimise`] does the graph, [`correct_poses`] the whole
//! recording). The solver is [`tiny_solver`]'s Levenberg-Marquardt with sparse Cholesky, its
//! Jacobians by automatic differentiation.
//!
//! ```
//! use minav_core::posegraph::{Closure, PoseGraphConfig, optimise};
//! use minav_core::Pose2;
//!
//! // A square walked twice with a heading bias: the second lap comes back off.
//! let truth: Vec<Pose2> = (0..80).map(|i| {
//!     let (side, t) = ((i / 10) % 4, (i % 10) as f64 / 10.0);
//!     let (x, y) = [(t, 0.0), (1.0, t), (1.0 - t, 1.0), (0.0, 1.0 - t)][side];
//!     Pose2::new(4.0 * x, 4.0 * y, 0.0)
//! }).collect();
//! let mut odometry = vec![truth[0]];
//! for w in truth.windows(2) {
//!     let step = w[0].inverse().compose(&w[1]);
//!     let last = *odometry.last().unwrap();
//!     odometry.push(last.compose(&Pose2::new(step.x, step.y, step.yaw + 0.01)));
//! }
//! let closures: Vec<Closure> = (0..40).map(|i| Closure { a: i, b: i + 40 }).collect();
//! let corrected = optimise(&odometry, &closures, &PoseGraphConfig::default()).unwrap();
//! let off = |p: &[Pose2]| p[40..].iter().zip(&truth[40..]).map(|(a, b)| a.distance(b)).fold(0.0, f64::max);
//! assert!(off(&odometry) > 1.0 && off(&corrected.poses) < off(&odometry) / 2.0);
//! ```

use std::collections::HashMap;
use std::path::Path;

use ndarray::{Array2, ArrayView2};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tiny_solver::factors::Factor;
use tiny_solver::loss_functions::CauchyLoss;
use tiny_solver::na;
use tiny_solver::optimizer::{LevenbergMarquardtOptimizer, Optimizer, OptimizerOptions};

use crate::error::{Error, Result};
use crate::files::{read_json, write_json};
use crate::localize::nearest_indices_batched;
use crate::processed::{ProcessedDataset, read_npy, write_npy};
use crate::types::{Pose2, wrap_angle};

/// The corrected poses' file in a processed dataset's directory, beside the recording's own
/// `poses.npy`: `[N, 3]` f32 (x, y, yaw).
pub const CORRECTED_POSES: &str = "poses-corrected.npy";
/// What made [`CORRECTED_POSES`] and how the optimisation went ([`PoseGraphFile`]).
pub const POSE_GRAPH: &str = "pose-graph.json";

/// How a recording's poses are corrected. See the [module docs](self).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseGraphConfig {
    /// Records per node of the graph. Default 5 (one a second at 5 Hz).
    pub keyframe_every: usize,
    /// Closures join only records at least this many apart in recorded order, so that they
    /// tie together visits, not one visit's neighbouring frames. Default 1500 (5 minutes at
    /// 5 Hz).
    pub min_gap_records: usize,
    /// Of the nodes' nearest matches (in embedding), the fraction with the nearest matches
    /// taken as closures. Default 0.5.
    pub closure_fraction: f64,
    /// The odometry's position error between two nodes: this many metres plus
    /// `odometry_error_per_m` of the distance between them. Default 0.02 m.
    pub odometry_error_m: f64,
    /// Default 0.05 (5% of the distance travelled).
    pub odometry_error_per_m: f64,
    /// The odometry's heading error between two nodes: this many radians plus
    /// `odometry_heading_per_rad` of the angle turned and `odometry_heading_per_m` of the
    /// distance. Default 0.005 rad.
    pub odometry_heading_rad: f64,
    /// Default 0.05.
    pub odometry_heading_per_rad: f64,
    /// Default 0.02 rad per metre.
    pub odometry_heading_per_m: f64,
    /// Two views that match are taken within this distance of each other; a closure costs
    /// nothing inside it. Default 0.5 m.
    pub closure_radius_m: f64,
    /// The error of a closure beyond its radius. Default 0.3 m.
    pub closure_error_m: f64,
    /// Two views that match face within this angle of each other. Default 0.35 rad (20°).
    pub closure_heading_rad: f64,
    /// The error of a closure's heading beyond it. Default 0.2 rad.
    pub closure_heading_error_rad: f64,
    /// The Cauchy loss's scale on the closures, one optimisation per entry, in units of the
    /// closures' errors. Default `[100, 30, 10, 3, 1]`.
    pub robust_schedule: Vec<f64>,
    /// Levenberg-Marquardt iterations per round at most. Default 30.
    pub max_iterations: usize,
}

impl Default for PoseGraphConfig {
    fn default() -> Self {
        Self {
            keyframe_every: 5,
            min_gap_records: 1500,
            closure_fraction: 0.5,
            odometry_error_m: 0.02,
            odometry_error_per_m: 0.05,
            odometry_heading_rad: 0.005,
            odometry_heading_per_rad: 0.05,
            odometry_heading_per_m: 0.02,
            closure_radius_m: 0.25,
            closure_error_m: 0.2,
            closure_heading_rad: 0.15,
            closure_heading_error_rad: 0.1,
            robust_schedule: vec![100.0, 30.0, 10.0, 3.0, 1.0],
            max_iterations: 30,
        }
    }
}

impl PoseGraphConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad one: a zero `keyframe_every`, a fraction
    /// outside (0, 1], a negative or non-finite distance or angle, a non-positive error, an
    /// empty schedule or one with a non-positive scale, zero iterations.
    pub fn validate(&self) -> Result<()> {
        if self.keyframe_every == 0 {
            return Err(Error::config("keyframe_every", 0, "must be >= 1"));
        }
        if !(self.closure_fraction > 0.0 && self.closure_fraction <= 1.0) {
            return Err(Error::config("closure_fraction", self.closure_fraction, "must be in (0, 1]"));
        }
        let at_least_zero = [
            ("odometry_error_per_m", self.odometry_error_per_m),
            ("odometry_heading_per_rad", self.odometry_heading_per_rad),
            ("odometry_heading_per_m", self.odometry_heading_per_m),
            ("closure_radius_m", self.closure_radius_m),
            ("closure_heading_rad", self.closure_heading_rad),
        ];
        for (name, v) in at_least_zero {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::config(name, v, "must be finite and >= 0"));
            }
        }
        let positive = [
            ("odometry_error_m", self.odometry_error_m),
            ("odometry_heading_rad", self.odometry_heading_rad),
            ("closure_error_m", self.closure_error_m),
            ("closure_heading_error_rad", self.closure_heading_error_rad),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(name, v, "must be finite and > 0"));
            }
        }
        if self.robust_schedule.is_empty() {
            return Err(Error::config("robust_schedule", "[]", "needs at least one scale"));
        }
        if let Some(s) = self.robust_schedule.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(Error::config("robust_schedule", s, "every scale must be finite and > 0"));
        }
        if self.max_iterations == 0 {
            return Err(Error::config("max_iterations", 0, "must be >= 1"));
        }
        Ok(())
    }
}

/// Two nodes taken to show one place (indices into the poses [`optimise`] is given).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Closure {
    /// One node.
    pub a: usize,
    /// The other.
    pub b: usize,
}

/// What [`optimise`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Optimised {
    /// The corrected poses, one per node; the first is the odometry's.
    pub poses: Vec<Pose2>,
    /// Closures whose two poses end within their radius plus one error (in position) of each
    /// other: those the corrected map agrees with.
    pub agreeing: usize,
}

/// The odometry between two poses `a` to `b`, as the residual measures it: `b` seen from `a`.
#[derive(Debug, Clone)]
struct OdometryEdge {
    step: Pose2,
    error_m: f64,
    error_rad: f64,
}

impl<T: na::RealField> Factor<T> for OdometryEdge {
    fn residual_func(&self, params: &[na::DVector<T>]) -> na::DVector<T> {
        let (a, b) = (&params[0], &params[1]);
        let (dx, dy) = (b[0].clone() - a[0].clone(), b[1].clone() - a[1].clone());
        let (s, c) = a[2].clone().sin_cos();
        let x = c.clone() * dx.clone() + s.clone() * dy.clone();
        let y = c * dy - s * dx;
        let turn = wrapped(b[2].clone() - a[2].clone() - real(self.step.yaw));
        let (em, er) = (real::<T>(self.error_m), real::<T>(self.error_rad));
        na::DVector::from_vec(vec![(x - real(self.step.x)) / em.clone(), (y - real(self.step.y)) / em, turn / er])
    }
}

/// Two poses taken to show one place: no cost within the radius and the heading tolerance,
/// the distance beyond them (over its error) after.
#[derive(Debug, Clone)]
struct ClosureEdge {
    radius_m: f64,
    error_m: f64,
    heading_rad: f64,
    heading_error_rad: f64,
}

impl<T: na::RealField> Factor<T> for ClosureEdge {
    fn residual_func(&self, params: &[na::DVector<T>]) -> na::DVector<T> {
        let (a, b) = (&params[0], &params[1]);
        let (dx, dy) = (b[0].clone() - a[0].clone(), b[1].clone() - a[1].clone());
        let norm = (dx.clone() * dx.clone() + dy.clone() * dy.clone()).sqrt();
        let zero = T::zero();
        let (x, y) = if norm.clone() > real(self.radius_m) {
            let scale = (norm.clone() - real(self.radius_m)) / (norm * real(self.error_m));
            (dx * scale.clone(), dy * scale)
        } else {
            (zero.clone(), zero.clone())
        };
        let turn = wrapped(b[2].clone() - a[2].clone());
        let beyond = turn.clone().abs() - real(self.heading_rad);
        let heading = if beyond > zero { beyond * turn.signum() / real(self.heading_error_rad) } else { T::zero() };
        na::DVector::from_vec(vec![x, y, heading])
    }
}

/// `a` wrapped into (-pi, pi], differentiably.
fn wrapped<T: na::RealField>(a: T) -> T {
    a.clone().sin().atan2(a.cos())
}

fn real<T: na::RealField>(v: f64) -> T {
    T::from_f64(v).expect("a RealField holds an f64")
}

fn node(i: usize) -> String {
    format!("x{i}")
}

/// The poses of a graph of `odometry` (one pose per node, in order: consecutive nodes joined
/// by what the odometry measured between them) and `closures`, optimised as the [module
/// docs](self) say. The first node stays where the odometry put it.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for an invalid config; [`Error::Shape`] for a closure naming a node
/// past the end or joining a node to itself, or a non-finite pose; [`Error::Inconsistent`] when
/// the solver fails (its linear system cannot be solved).
pub fn optimise(odometry: &[Pose2], closures: &[Closure], config: &PoseGraphConfig) -> Result<Optimised> {
    config.validate()?;
    if let Some(i) = odometry.iter().position(|p| !p.is_finite()) {
        return Err(Error::shape("pose graph odometry", "finite poses", format!("a non-finite pose at node {i}")));
    }
    if let Some(c) = closures.iter().find(|c| c.a.max(c.b) >= odometry.len() || c.a == c.b) {
        return Err(Error::shape(
            "pose graph closures",
            format!("two different nodes below {}", odometry.len()),
            format!("{} and {}", c.a, c.b),
        ));
    }
    if odometry.len() < 2 || closures.is_empty() {
        return Ok(Optimised { poses: odometry.to_vec(), agreeing: 0 });
    }
    let mut values: HashMap<String, na::DVector<f64>> =
        odometry.iter().enumerate().map(|(i, p)| (node(i), na::DVector::from_vec(vec![p.x, p.y, p.yaw]))).collect();
    let closure = ClosureEdge {
        radius_m: config.closure_radius_m,
        error_m: config.closure_error_m,
        heading_rad: config.closure_heading_rad,
        heading_error_rad: config.closure_heading_error_rad,
    };
    let options = OptimizerOptions { max_iteration: config.max_iterations, ..OptimizerOptions::default() };
    for &scale in &config.robust_schedule {
        let mut problem = tiny_solver::Problem::new();
        for (i, w) in odometry.windows(2).enumerate() {
            let step = w[0].inverse().compose(&w[1]);
            let metres = step.x.hypot(step.y);
            let edge = OdometryEdge {
                step,
                error_m: config.odometry_error_m + config.odometry_error_per_m * metres,
                error_rad: config.odometry_heading_rad
                    + config.odometry_heading_per_rad * step.yaw.abs()
                    + config.odometry_heading_per_m * metres,
            };
            problem.add_residual_block(3, &[&node(i), &node(i + 1)], Box::new(edge), None);
        }
        for c in closures {
            let loss = Box::new(CauchyLoss::new(scale));
            problem.add_residual_block(3, &[&node(c.a), &node(c.b)], Box::new(closure.clone()), Some(loss));
        }
        for k in 0..3 {
            problem.fix_variable(&node(0), k);
        }
        values = LevenbergMarquardtOptimizer::default().optimize(&problem, &values, Some(options.clone())).ok_or_else(
            || Error::Inconsistent {
                path: "pose graph".into(),
                field: "optimisation".into(),
                reason: format!("the solver failed at robust scale {scale}"),
            },
        )?;
    }
    let poses: Vec<Pose2> = (0..odometry.len())
        .map(|i| {
            let v = &values[&node(i)];
            Pose2::new(v[0], v[1], wrap_angle(v[2]))
        })
        .collect();
    let agreeing = closures
        .iter()
        .filter(|c| {
            let (a, b) = (poses[c.a], poses[c.b]);
            (a.x - b.x).hypot(a.y - b.y) <= config.closure_radius_m + config.closure_error_m
        })
        .count();
    Ok(Optimised { poses, agreeing })
}

/// The nodes' closures from their embeddings (`embeddings` one row per node, `records` each
/// node's record index): each node's nearest node at least `min_gap_records` away in records,
/// the `closure_fraction` nearest of these pairs kept, in node order.
///
/// # Panics
///
/// If `records` is not as long as `embeddings` has rows.
pub fn propose_closures(embeddings: ArrayView2<'_, f32>, records: &[usize], config: &PoseGraphConfig) -> Vec<Closure> {
    assert_eq!(embeddings.nrows(), records.len(), "one record index per node");
    let gap = config.min_gap_records;
    let nearest = nearest_indices_batched(embeddings, embeddings, 1, |q, r| records[q].abs_diff(records[r]) < gap);
    let mut pairs: Vec<(f32, Closure)> = (0..records.len())
        .filter_map(|a| {
            let b = *nearest[a].first()?;
            let d = embeddings.row(a).iter().zip(embeddings.row(b)).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
            Some((d, Closure { a: a.min(b), b: a.max(b) }))
        })
        .collect();
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1.a, x.1.b).cmp(&(y.1.a, y.1.b))));
    pairs.dedup_by_key(|x| x.1);
    let keep = ((pairs.len() as f64) * config.closure_fraction).ceil() as usize;
    let mut kept: Vec<Closure> = pairs.into_iter().take(keep).map(|(_, c)| c).collect();
    kept.sort_by_key(|c| (c.a, c.b));
    kept
}

/// How a recording's poses were corrected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseGraphReport {
    /// Records.
    pub records: usize,
    /// Nodes of the graph.
    pub nodes: usize,
    /// Closures proposed ([`propose_closures`]).
    pub closures: usize,
    /// Of them, those the corrected map agrees with ([`Optimised::agreeing`]).
    pub agreeing: usize,
    /// Root mean square of how far the correction moved the records, metres.
    pub moved_rms_m: f64,
    /// The largest such move, metres.
    pub moved_max_m: f64,
}

impl PoseGraphReport {
    /// One line for a person.
    pub fn summary(&self) -> String {
        format!(
            "{} nodes, {} loop closures ({} agree with the corrected map), records moved {:.3} m rms, {:.3} m at most",
            self.nodes, self.closures, self.agreeing, self.moved_rms_m, self.moved_max_m
        )
    }
}

/// `poses` (one per record, in recorded order) corrected with the loop closures that
/// `embeddings` (one row per record) show: the graph of every
/// [`keyframe_every`](PoseGraphConfig::keyframe_every)-th record and the last, [`optimise`]d,
/// and each record between two nodes moved by the nodes' corrections blended by its place
/// between them.
///
/// # Errors
///
/// [`Error::Shape`] when `embeddings` has another number of rows than `poses`; [`optimise`]'s.
pub fn correct_poses(
    poses: &[Pose2],
    embeddings: ArrayView2<'_, f32>,
    config: &PoseGraphConfig,
) -> Result<(Vec<Pose2>, PoseGraphReport)> {
    config.validate()?;
    let n = poses.len();
    if embeddings.nrows() != n {
        return Err(Error::shape("pose graph embeddings", format!("{n} rows, one per pose"), embeddings.nrows()));
    }
    let mut records: Vec<usize> = (0..n).step_by(config.keyframe_every).collect();
    if n > 0 && records.last() != Some(&(n - 1)) {
        records.push(n - 1);
    }
    let odometry: Vec<Pose2> = records.iter().map(|&r| poses[r]).collect();
    let node_embeddings = embeddings.select(ndarray::Axis(0), &records);
    let closures = propose_closures(node_embeddings.view(), &records, config);
    let optimised = optimise(&odometry, &closures, config)?;
    // Each node's correction: the rigid motion taking its odometry pose to its corrected one.
    let corrections: Vec<Pose2> = optimised.poses.iter().zip(&odometry).map(|(c, o)| c.compose(&o.inverse())).collect();
    let mut corrected = Vec::with_capacity(n);
    for (k, w) in records.windows(2).enumerate() {
        let (from, to) = (w[0], w[1]);
        for (i, pose) in poses[from..to].iter().enumerate() {
            let t = i as f64 / (to - from) as f64;
            corrected.push(blend(&corrections[k], &corrections[k + 1], t).compose(pose));
        }
    }
    if let Some(&last) = corrections.last() {
        corrected.push(last.compose(&poses[n - 1]));
    }
    let moved: Vec<f64> = corrected.iter().zip(poses).map(|(c, p)| c.distance(p)).collect();
    let report = PoseGraphReport {
        records: n,
        nodes: records.len(),
        closures: closures.len(),
        agreeing: optimised.agreeing,
        moved_rms_m: rms(&moved),
        moved_max_m: moved.iter().copied().fold(0.0, f64::max),
    };
    Ok((corrected, report))
}

/// `a` and `b` mixed, `t` of the way to `b` (translation linearly, heading the short way).
fn blend(a: &Pose2, b: &Pose2, t: f64) -> Pose2 {
    let turn = wrap_angle(b.yaw - a.yaw);
    Pose2::new(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y), wrap_angle(a.yaw + t * turn))
}

fn rms(v: &[f64]) -> f64 {
    if v.is_empty() { 0.0 } else { (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt() }
}

/// What [`CORRECTED_POSES`] was made from and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseGraphFile {
    /// The configuration.
    pub config: PoseGraphConfig,
    /// SHA-256 of the recorded poses and the embeddings the correction read.
    pub inputs_sha256: String,
    /// How it went.
    pub report: PoseGraphReport,
}

/// The dataset's poses and embeddings, hashed: what a correction depends on beside its config.
fn inputs_sha256(poses: ArrayView2<'_, f32>, embeddings: ArrayView2<'_, f32>) -> String {
    let mut h = Sha256::new();
    for a in [poses, embeddings] {
        h.update((a.nrows() as u64).to_le_bytes());
        h.update((a.ncols() as u64).to_le_bytes());
        for v in a {
            h.update(v.to_le_bytes());
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// What [`correct_into`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Corrected {
    /// The dataset with its poses corrected (the rest as it was).
    pub dataset: ProcessedDataset,
    /// How the correction went.
    pub report: PoseGraphReport,
    /// The correction was already in `dir`, made from the same poses, embeddings and config,
    /// and read back.
    pub kept: bool,
}

/// `dataset` (the processed dataset in `dir`) with its recorded poses corrected
/// ([`correct_poses`] on its embeddings), the corrected poses written to [`CORRECTED_POSES`]
/// in `dir` beside its `poses.npy` (which stays as it was) and the config and report to
/// [`POSE_GRAPH`]. A correction already there, made from the same poses, embeddings and
/// config, is read back instead.
///
/// # Errors
///
/// [`Error::Inconsistent`] naming `poses.npy` when the dataset has no poses; [`correct_poses`]'s;
/// [`Error::Io`] naming a file that cannot be written.
pub fn correct_into(dataset: &ProcessedDataset, dir: &Path, config: &PoseGraphConfig) -> Result<Corrected> {
    let recorded = dataset.poses.as_ref().ok_or_else(|| Error::Inconsistent {
        path: dir.join("poses.npy"),
        field: "poses".into(),
        reason: "the dataset has no recorded poses to correct".into(),
    })?;
    let sha = inputs_sha256(recorded.view(), dataset.embeddings.view());
    let (poses_path, file_path) = (dir.join(CORRECTED_POSES), dir.join(POSE_GRAPH));
    if let Ok(file) = read_json::<PoseGraphFile>(&file_path)
        && file.config == *config
        && file.inputs_sha256 == sha
        && let Ok(poses) = read_npy::<f32, ndarray::Ix2>(&poses_path)
        && poses.dim() == recorded.dim()
    {
        let mut dataset = dataset.clone();
        dataset.poses = Some(poses);
        return Ok(Corrected { dataset, report: file.report, kept: true });
    }
    let poses: Vec<Pose2> =
        recorded.rows().into_iter().map(|r| Pose2::new(f64::from(r[0]), f64::from(r[1]), f64::from(r[2]))).collect();
    let (corrected, report) = correct_poses(&poses, dataset.embeddings.view(), config)?;
    let array = Array2::from_shape_fn((corrected.len(), 3), |(i, j)| {
        let p = corrected[i];
        [p.x, p.y, p.yaw][j] as f32
    });
    write_npy(&poses_path, &array)?;
    write_json(&file_path, &PoseGraphFile { config: config.clone(), inputs_sha256: sha, report: report.clone() })?;
    let mut dataset = dataset.clone();
    dataset.poses = Some(array);
    Ok(Corrected { dataset, report, kept: false })
}
