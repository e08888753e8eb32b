//! Waypoints along the exploration: a test-time guide that hands a goal-conditioned policy a
//! nearer goal on the way to a far one.
//!
//! A policy trained offline on hindsight goals learns near goals first: the value of a goal
//! reaches a state only as far as temporal differences have carried it, so within a short
//! training budget the policy drives well to goals a metre or two away and times out on those
//! five metres away (docs/results.md, "Where the defaults fail"). The exploration itself says
//! where the robot can go: every recorded pose is a place the robot has been. [`RouteMap`] bins
//! the recorded positions into square cells, joins neighbouring visited cells into a graph
//! (diagonals only where both sides were visited too, so a route does not cut a wall's
//! corner), and finds the shortest route through visited cells from the robot to the goal.
//! The policy is then given, in place of the goal, the point `lookahead_m` along that route,
//! until the goal itself is that near ([`Guided`]). The arrival test and every finish of the
//! navigate loop still judge the real goal.
//!
//! It works on [`PoseFeatures`]: the features of a [`LocalizedEncoder`](crate::localize), which
//! are those of a pose estimate. The robot's and the goal's cells are the visited cells whose
//! features are nearest theirs, and a waypoint is the features of a cell's centre, with the
//! goal's heading or the route's ([`WaypointHeading`]). An encoder whose features are not pose
//! features has no place to read, and cannot be guided this way.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::path::Path;

use ndarray::{Array2, ArrayView2};
use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::agent::{Batch, Metrics, OfflineAgent};
use crate::error::{Error, Result};
use crate::pose_features::{PoseFeatureConfig, PoseFeatures};
use crate::types::{Action, Pose2};

/// The heading a waypoint is given.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaypointHeading {
    /// The goal's (as its features say): the robot turns towards it on the way, so that the
    /// last stretch, to the goal itself, needs no turn.
    Goal,
    /// The direction of the route from the robot's cell to the waypoint.
    Travel,
}

/// How waypoints are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaypointConfig {
    /// Side of the square cells the recorded positions are binned into, metres. Default 0.2.
    pub cell_m: f64,
    /// How far along the route the waypoint lies, metres; the policy gets the goal itself once
    /// the route to it is no longer than this. Default 1.5.
    pub lookahead_m: f64,
    /// The waypoint's heading. Default [`WaypointHeading::Goal`].
    pub heading: WaypointHeading,
    /// How far from the explored area's edge a route keeps where it can, metres. A cell's
    /// clearance is the distance from its centre to the nearest unvisited cell's (or to the
    /// nearest cell beyond the recording's extent), at most this; a metre through a cell of
    /// clearance `c` costs `1 + clearance_cost * (clearance_m - c) / clearance_m` (a step, the
    /// mean of its two cells'). The edge of where the robot went is where the walls stopped
    /// it, so a route along it leads the policy into the safety layer's stop zone. 0 (or
    /// `clearance_cost` 0) leaves every metre at cost 1. Default 0.6 (docs/results.md,
    /// "Routes that keep off the edge").
    pub clearance_m: f64,
    /// What a metre at the edge costs beyond 1 (see `clearance_m`). Default 2.
    pub clearance_cost: f64,
}

impl Default for WaypointConfig {
    fn default() -> Self {
        Self { cell_m: 0.2, lookahead_m: 1.5, heading: WaypointHeading::Goal, clearance_m: 0.6, clearance_cost: 2.0 }
    }
}

impl WaypointConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if !(self.cell_m.is_finite() && self.cell_m > 0.0) {
            return Err(Error::config("waypoints.cell_m", self.cell_m, "must be finite and > 0"));
        }
        if !(self.lookahead_m.is_finite() && self.lookahead_m > 0.0) {
            return Err(Error::config("waypoints.lookahead_m", self.lookahead_m, "must be finite and > 0"));
        }
        if !(self.clearance_m.is_finite() && self.clearance_m >= 0.0) {
            return Err(Error::config("waypoints.clearance_m", self.clearance_m, "must be finite and >= 0"));
        }
        if !(self.clearance_cost.is_finite() && self.clearance_cost >= 0.0) {
            return Err(Error::config("waypoints.clearance_cost", self.clearance_cost, "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// The cells a recording visited, the graph joining them, and the pose features of their
/// centres.
#[derive(Debug, Clone)]
pub struct RouteMap {
    config: WaypointConfig,
    features: PoseFeatures,
    /// Values of the position part of the features (`2 * frequencies`).
    position_dim: usize,
    /// The corner of cell (0, 0), metres.
    origin: (f64, f64),
    rows: usize,
    cols: usize,
    /// Per grid square (row-major), its index among the visited cells, or `u32::MAX`.
    slot: Vec<u32>,
    /// The visited cells' (row, column), in row-major order.
    cells: Vec<(usize, usize)>,
    /// The position part of each visited cell centre's features, one row per cell.
    centres: Array2<f32>,
    /// What a metre through each visited cell costs (1 with the clearance off).
    weight: Vec<f64>,
}

/// More cells than this is a cell size far too small for the recording's extent.
const MAX_SQUARES: usize = 50_000_000;

/// The distance from the centre of grid square `(row, col)` to the nearest unvisited square's
/// centre (a square beyond the grid counts as unvisited), at most `limit`: squares of side `side`,
/// `visited` row-major over `rows` x `cols`.
fn clearance_of(visited: &[bool], rows: usize, cols: usize, (row, col): (usize, usize), side: f64, limit: f64) -> f64 {
    let reach = (limit / side).ceil() as isize;
    let mut nearest = limit;
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            let d = side * ((dr * dr + dc * dc) as f64).sqrt();
            if d >= nearest || (dr == 0 && dc == 0) {
                continue;
            }
            let free = match (row.checked_add_signed(dr), col.checked_add_signed(dc)) {
                (Some(r), Some(c)) if r < rows && c < cols => visited[r * cols + c],
                _ => false,
            };
            if !free {
                nearest = d;
            }
        }
    }
    nearest
}

/// The centre of grid square `(row, col)` of side `side` whose square (0, 0) has its corner at
/// `origin`, metres.
fn centre_of(origin: (f64, f64), side: f64, (row, col): (usize, usize)) -> (f64, f64) {
    (origin.0 + (col as f64 + 0.5) * side, origin.1 + (row as f64 + 0.5) * side)
}

impl RouteMap {
    /// The map of the recorded `poses` (`[N, 3]`: x, y, yaw; a processed dataset's
    /// `poses.npy`), for features made by `features` (the localizer's).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a bad config, [`Error::Shape`] unless `poses` has 3 columns
    /// and at least one row, [`Error::NonFinite`] for a non-finite pose.
    pub fn new(poses: ArrayView2<'_, f32>, features: &PoseFeatureConfig, config: &WaypointConfig) -> Result<Self> {
        config.validate()?;
        if poses.ncols() != 3 || poses.nrows() == 0 {
            return Err(Error::shape("recorded poses", "[N >= 1, 3] (x, y, yaw)", format!("{:?}", poses.dim())));
        }
        if let Some(index) = poses.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "recorded poses".into(), index });
        }
        let pose_features = PoseFeatures::new(features)?;
        let xs = poses.column(0);
        let ys = poses.column(1);
        let lo = |v: ndarray::ArrayView1<'_, f32>| v.iter().fold(f64::INFINITY, |m, &x| m.min(f64::from(x)));
        let hi = |v: ndarray::ArrayView1<'_, f32>| v.iter().fold(f64::NEG_INFINITY, |m, &x| m.max(f64::from(x)));
        let c = config.cell_m;
        let origin = ((lo(xs) / c).floor() * c, (lo(ys) / c).floor() * c);
        let cols = ((hi(xs) - origin.0) / c).floor() as usize + 1;
        let rows = ((hi(ys) - origin.1) / c).floor() as usize + 1;
        if rows.saturating_mul(cols) > MAX_SQUARES {
            return Err(Error::config(
                "waypoints.cell_m",
                c,
                format!("gives {rows} x {cols} cells over the recording's extent; use larger cells"),
            ));
        }
        let mut visited = vec![false; rows * cols];
        for p in poses.rows() {
            let col = (((f64::from(p[0]) - origin.0) / c).floor() as usize).min(cols - 1);
            let row = (((f64::from(p[1]) - origin.1) / c).floor() as usize).min(rows - 1);
            visited[row * cols + col] = true;
        }
        let mut slot = vec![u32::MAX; rows * cols];
        let mut cells = Vec::new();
        for (i, _) in visited.iter().enumerate().filter(|(_, v)| **v) {
            slot[i] = cells.len() as u32;
            cells.push((i / cols, i % cols));
        }
        let position_dim = 2 * features.frequencies;
        let centre_poses: Vec<Pose2> = cells
            .iter()
            .map(|&cell| {
                let (x, y) = centre_of(origin, c, cell);
                Pose2 { x, y, yaw: 0.0 }
            })
            .collect();
        let centres = pose_features.of_each(&centre_poses).slice_move(ndarray::s![.., ..position_dim]);
        let (limit, cost) = (config.clearance_m, config.clearance_cost);
        let weight = cells
            .iter()
            .map(|&cell| {
                if limit > 0.0 && cost > 0.0 {
                    1.0 + cost * (limit - clearance_of(&visited, rows, cols, cell, c, limit)) / limit
                } else {
                    1.0
                }
            })
            .collect();
        Ok(Self {
            config: *config,
            features: pose_features,
            position_dim,
            origin,
            rows,
            cols,
            slot,
            cells,
            centres,
            weight,
        })
    }

    /// The config it was built with.
    pub fn config(&self) -> &WaypointConfig {
        &self.config
    }

    /// The number of visited cells.
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// True if no cell was visited (never: a map has at least one pose).
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// The feature dimension it reads and writes.
    pub fn dim(&self) -> usize {
        self.features.dim()
    }

    /// The centre of a cell, metres.
    fn centre(&self, cell: (usize, usize)) -> (f64, f64) {
        centre_of(self.origin, self.config.cell_m, cell)
    }

    /// The visited cell nearest a feature vector's position (the largest dot product of the
    /// position parts; every centre's has norm 1, so that is the nearest in features), ties to
    /// the earlier cell.
    pub fn nearest_cell(&self, features: &[f32]) -> Result<usize> {
        self.check(features, "features")?;
        let q = &features[..self.position_dim];
        let mut best = (f32::NEG_INFINITY, 0);
        for (i, row) in self.centres.rows().into_iter().enumerate() {
            let d: f32 = row.iter().zip(q).map(|(a, b)| a * b).sum();
            if d > best.0 {
                best = (d, i);
            }
        }
        Ok(best.1)
    }

    /// The centre of visited cell `i`, metres.
    ///
    /// # Panics
    ///
    /// If `i` is not below [`len`](Self::len).
    pub fn cell_centre(&self, i: usize) -> (f64, f64) {
        self.centre(self.cells[i])
    }

    /// The visited neighbours of visited cell `i` and the steps' lengths, metres: the four
    /// sides, and the diagonals whose two sides were both visited.
    fn neighbours(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (row, col) = self.cells[i];
        let at = move |dr: isize, dc: isize| -> Option<usize> {
            let r = row.checked_add_signed(dr)?;
            let c = col.checked_add_signed(dc)?;
            if r >= self.rows || c >= self.cols {
                return None;
            }
            let s = self.slot[r * self.cols + c];
            (s != u32::MAX).then_some(s as usize)
        };
        let side = self.config.cell_m;
        let diagonal = side * std::f64::consts::SQRT_2;
        [(-1, 0), (0, -1), (0, 1), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)].into_iter().filter_map(
            move |(dr, dc)| {
                let n = at(dr, dc)?;
                if dr != 0 && dc != 0 {
                    at(dr, 0)?;
                    at(0, dc)?;
                    Some((n, diagonal))
                } else {
                    Some((n, side))
                }
            },
        )
    }

    /// What the step of `metres` between neighbouring cells `i` and `n` costs: its length, times
    /// the mean of the two cells' weights (1 each with the clearance off).
    fn step_cost(&self, i: usize, n: usize, metres: f64) -> f64 {
        metres * 0.5 * (self.weight[i] + self.weight[n])
    }

    /// The cost of the cheapest route through visited cells from every visited cell to cell
    /// `to` (infinite where none joins them): Dijkstra's, ties broken by cell index. With the
    /// clearance off ([`WaypointConfig::clearance_m`]) the cost is the route's length, metres.
    ///
    /// # Panics
    ///
    /// If `to` is not below [`len`](Self::len).
    pub fn distances_to(&self, to: usize) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; self.cells.len()];
        dist[to] = 0.0;
        // Non-negative f64 distances order as their bits.
        let mut heap = BinaryHeap::from([Reverse((0u64, to))]);
        while let Some(Reverse((bits, i))) = heap.pop() {
            let d = f64::from_bits(bits);
            if d > dist[i] {
                continue;
            }
            for (n, step) in self.neighbours(i) {
                let nd = d + self.step_cost(i, n, step);
                if nd < dist[n] {
                    dist[n] = nd;
                    heap.push(Reverse((nd.to_bits(), n)));
                }
            }
        }
        dist
    }

    /// The first cell at least `lookahead` metres along the cheapest route from `from` to the
    /// cell `dist` was found for (by [`distances_to`](Self::distances_to)); the goal's own cell
    /// when the route is shorter, and `from` when no route joins them.
    pub fn along(&self, dist: &[f64], from: usize, lookahead: f64) -> usize {
        self.walk(dist, from, lookahead).0
    }

    /// Follows the cheapest route from `from`, one step at a time to the neighbour through
    /// which `dist` is cheapest (ties to the earlier cell), until `lookahead` metres are behind
    /// or the goal's cell is reached. Returns the cell, the metres and the cost walked.
    fn walk(&self, dist: &[f64], from: usize, lookahead: f64) -> (usize, f64, f64) {
        let (mut at, mut metres, mut cost) = (from, 0.0, 0.0);
        while dist[at] > 0.0 && metres < lookahead {
            let mut next: Option<(f64, usize, f64, f64)> = None;
            for (n, step) in self.neighbours(at) {
                let c = self.step_cost(at, n, step);
                let via = dist[n] + c;
                if dist[n] < dist[at] && next.is_none_or(|(best, m, _, _)| via < best || (via == best && n < m)) {
                    next = Some((via, n, step, c));
                }
            }
            let Some((_, n, step, c)) = next else { break };
            (at, metres, cost) = (n, metres + step, cost + c);
        }
        (at, metres, cost)
    }

    /// The goal to give the policy instead of `goal`, seen from the features `latest` of the
    /// robot's latest view: the features of the waypoint `lookahead_m` along the route to the
    /// goal, or `None` (drive to the goal itself) when the route is no longer than that or no
    /// route joins the two cells.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] unless both have [`dim`](Self::dim) values.
    pub fn subgoal(&self, latest: &[f32], goal: &[f32]) -> Result<Option<Vec<f32>>> {
        self.subgoal_on(latest, goal, &self.routes_to(goal)?)
    }

    /// The lengths of the shortest routes from every visited cell to the cell of the goal
    /// features `goal` ([`distances_to`](Self::distances_to) its
    /// [`nearest_cell`](Self::nearest_cell)): what [`subgoal_on`](Self::subgoal_on) reads, for a
    /// caller that asks for the subgoals of one goal from many views.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] unless `goal` has [`dim`](Self::dim) values.
    pub fn routes_to(&self, goal: &[f32]) -> Result<Vec<f64>> {
        self.check(goal, "goal features")?;
        Ok(self.distances_to(self.nearest_cell(goal)?))
    }

    /// [`subgoal`](Self::subgoal) with the routes to the goal already found (`dist`, from
    /// [`routes_to`](Self::routes_to) of the same `goal`).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] unless both feature vectors have [`dim`](Self::dim) values and `dist`
    /// one per visited cell.
    pub fn subgoal_on(&self, latest: &[f32], goal: &[f32], dist: &[f64]) -> Result<Option<Vec<f32>>> {
        self.check(goal, "goal features")?;
        if dist.len() != self.len() {
            return Err(Error::shape("route lengths", self.len(), dist.len()));
        }
        let here = self.nearest_cell(latest)?;
        if !dist[here].is_finite() {
            return Ok(None);
        }
        let (w, metres, _) = self.walk(dist, here, self.config.lookahead_m);
        if dist[w] == 0.0 && metres <= self.config.lookahead_m {
            return Ok(None);
        }
        let (x, y) = self.cell_centre(w);
        let yaw = match self.config.heading {
            WaypointHeading::Travel => {
                let (hx, hy) = self.cell_centre(here);
                (y - hy).atan2(x - hx)
            }
            WaypointHeading::Goal => {
                let h = &goal[self.position_dim..self.position_dim + 2];
                f64::from(h[1]).atan2(f64::from(h[0]))
            }
        };
        Ok(Some(self.features.of(&Pose2 { x, y, yaw })))
    }

    fn check(&self, features: &[f32], what: &str) -> Result<()> {
        if features.len() != self.dim() {
            return Err(Error::shape(what, self.dim(), features.len()));
        }
        Ok(())
    }
}

/// An agent driven through waypoints: [`act`](OfflineAgent::act) gives the inner agent the
/// [`RouteMap::subgoal`] of its latest view in place of the goal (the last `goal.len()` values
/// of the state are the latest view's features). The routes to the latest goal are kept, so
/// that an episode's actions find them once. Everything else is the inner agent's.
#[derive(Debug)]
pub struct Guided<A> {
    agent: A,
    map: std::sync::Arc<RouteMap>,
    /// The goal last acted for and the routes to it ([`RouteMap::routes_to`]).
    routes: std::sync::Mutex<Option<(Vec<f32>, Vec<f64>)>>,
}

impl<A: OfflineAgent> Guided<A> {
    /// `agent` guided by `map`.
    pub fn new(agent: A, map: std::sync::Arc<RouteMap>) -> Self {
        Self { agent, map, routes: std::sync::Mutex::new(None) }
    }

    /// The agent inside.
    pub fn into_inner(self) -> A {
        self.agent
    }
}

impl<A: OfflineAgent> OfflineAgent for Guided<A> {
    fn update(&mut self, batch: &Batch, rng: &mut dyn Rng) -> Result<Metrics> {
        self.agent.update(batch, rng)
    }

    fn act(&self, state: &[f32], goal: &[f32]) -> Result<Action> {
        if state.len() < goal.len() {
            return Err(Error::shape("state", format!(">= {} values", goal.len()), state.len()));
        }
        let latest = &state[state.len() - goal.len()..];
        let subgoal = {
            // The cache holds no invariant a panic elsewhere could break.
            let mut routes = self.routes.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            if routes.as_ref().is_none_or(|(cached, _)| cached.as_slice() != goal) {
                *routes = Some((goal.to_vec(), self.map.routes_to(goal)?));
            }
            let (_, dist) = routes.as_ref().expect("the routes were just found");
            self.map.subgoal_on(latest, goal, dist)?
        };
        match subgoal {
            Some(waypoint) => self.agent.act(state, &waypoint),
            None => self.agent.act(state, goal),
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.agent.save(dir)
    }

    fn load(&mut self, dir: &Path) -> Result<()> {
        self.agent.load(dir)
    }

    fn steps(&self) -> u64 {
        self.agent.steps()
    }

    fn name(&self) -> String {
        self.agent.name()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::cell::RefCell;

    /// Poses at the centres of the `#`-free cells of an ASCII picture (row 0 at the bottom,
    /// so that the picture reads as a map with y up), one per cell, in cells of `cell` metres.
    fn poses_of(picture: &[&str], cell: f64) -> Array2<f32> {
        let mut rows = Vec::new();
        for (r, line) in picture.iter().rev().enumerate() {
            for (c, ch) in line.chars().enumerate() {
                if ch == '.' {
                    rows.extend([((c as f64 + 0.5) * cell) as f32, ((r as f64 + 0.5) * cell) as f32, 0.0]);
                }
            }
        }
        Array2::from_shape_vec((rows.len() / 3, 3), rows).unwrap()
    }

    fn map_of(picture: &[&str], lookahead_m: f64) -> RouteMap {
        let config = WaypointConfig { cell_m: 1.0, lookahead_m, ..WaypointConfig::default() };
        RouteMap::new(poses_of(picture, 1.0).view(), &PoseFeatureConfig::default(), &config).unwrap()
    }

    fn cell_at(map: &RouteMap, x: f64, y: f64) -> usize {
        (0..map.len()).find(|&i| map.cell_centre(i) == (x, y)).unwrap()
    }

    fn features_at(map: &RouteMap, x: f64, y: f64, yaw: f64) -> Vec<f32> {
        map.features.of(&Pose2 { x, y, yaw })
    }

    /// A U: the two arms are joined only through the bottom row.
    const U: [&str; 4] = [".#.", ".#.", ".#.", "..."];

    #[test]
    fn a_route_goes_round_the_unvisited_cells() {
        let map = map_of(&U, 1.0);
        assert_eq!(map.len(), 9);
        let top_right = cell_at(&map, 2.5, 3.5);
        let dist = map.distances_to(top_right);
        // From the top of the left arm: down 3, across 2, up 3 (no diagonal at the bottom
        // corners: each would cut the wall's corner).
        let from = cell_at(&map, 0.5, 3.5);
        let want = 8.0;
        assert!((dist[from] - want).abs() < 1e-12, "{} against {want}", dist[from]);
        // The waypoint 1 m along is down the left arm, not across the wall.
        assert_eq!(map.cell_centre(map.along(&dist, from, 1.0)), (0.5, 2.5));
        assert_eq!(map.cell_centre(map.along(&dist, from, 100.0)), (2.5, 3.5));
    }

    #[test]
    fn routes_keep_off_the_edge_where_there_is_room() {
        // A 5 x 9 hall, start and goal at the two ends of its bottom row.
        let hall = [".........", ".........", ".........", ".........", "........."];
        let poses = poses_of(&hall, 1.0);
        let features = PoseFeatureConfig::default();
        let plain = WaypointConfig { cell_m: 1.0, lookahead_m: 3.0, clearance_cost: 0.0, ..WaypointConfig::default() };
        let kept = WaypointConfig { clearance_m: 2.0, clearance_cost: 4.0, ..plain };
        let rows_walked = |config: &WaypointConfig| {
            let map = RouteMap::new(poses.view(), &features, config).unwrap();
            let dist = map.distances_to(cell_at(&map, 8.5, 0.5));
            let mut at = cell_at(&map, 0.5, 0.5);
            let mut ys = vec![map.cell_centre(at).1];
            while dist[at] > 0.0 {
                at = map.along(&dist, at, 1.0);
                ys.push(map.cell_centre(at).1);
            }
            (ys, map.cell_centre(map.along(&dist, cell_at(&map, 0.5, 0.5), 3.0)))
        };
        // Without the clearance the route runs along the bottom edge.
        let (ys, waypoint) = rows_walked(&plain);
        assert!(ys.iter().all(|&y| y == 0.5), "{ys:?}");
        assert_eq!(waypoint, (3.5, 0.5));
        // With it, the bottom row (1 m from the edge of the grid) costs 3 per metre and the row
        // above it (2 m) 1, so the route steps up, along, and back down to the goal; the
        // waypoint 3 m along (a diagonal and two sides: 3.41 m) is in the second row.
        let (ys, waypoint) = rows_walked(&kept);
        assert_eq!(ys.first(), Some(&0.5));
        assert_eq!(ys.last(), Some(&0.5));
        assert!(ys[1..ys.len() - 1].iter().all(|&y| y == 1.5), "{ys:?}");
        assert_eq!(waypoint, (3.5, 1.5));
        let map = RouteMap::new(poses.view(), &features, &kept).unwrap();
        let dist = map.distances_to(cell_at(&map, 8.5, 0.5));
        let want = 2.0 * std::f64::consts::SQRT_2 * 2.0 + 6.0;
        assert!((dist[cell_at(&map, 0.5, 0.5)] - want).abs() < 1e-12, "{}", dist[cell_at(&map, 0.5, 0.5)]);
    }

    #[test]
    fn clearance_counts_unvisited_cells_and_the_grid_edge() {
        let mut visited = vec![true; 25];
        visited[2 * 5 + 4] = false; // (row 2, col 4)
        // The middle cell: the unvisited one is 2 cells away, the grid's edge 3.
        assert!((clearance_of(&visited, 5, 5, (2, 2), 0.5, 5.0) - 1.0).abs() < 1e-12);
        // Capped at the limit.
        assert_eq!(clearance_of(&visited, 5, 5, (2, 2), 0.5, 0.7), 0.7);
        // A corner cell: the squares beyond the grid, one side away.
        assert!((clearance_of(&visited, 5, 5, (0, 0), 0.5, 5.0) - 0.5).abs() < 1e-12);
        // Diagonal: (row 1, col 3) is one diagonal from (2, 4).
        let d = clearance_of(&visited, 5, 5, (1, 3), 0.5, 5.0);
        assert!((d - 0.5 * std::f64::consts::SQRT_2).abs() < 1e-12, "{d}");
    }

    #[test]
    fn diagonals_do_not_cut_corners() {
        // Two cells touching only at a corner are not joined.
        let map = map_of(&[".#", "#."], 1.0);
        let dist = map.distances_to(0);
        assert!(dist[1].is_infinite());
        let map = map_of(&["..", "#."], 1.0);
        let dist = map.distances_to(cell_at(&map, 0.5, 1.5));
        assert!((dist[cell_at(&map, 1.5, 0.5)] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn subgoals_lead_along_the_route_and_hand_over_near_the_goal() {
        let map = map_of(&U, 1.5);
        let goal = features_at(&map, 2.5, 3.5, 1.0);
        // Far: a waypoint down the left arm (the first cell at least 1.5 m along), with the
        // goal's heading.
        let w = map.subgoal(&features_at(&map, 0.5, 3.5, -2.0), &goal).unwrap().unwrap();
        assert_eq!(w, features_at(&map, 0.5, 1.5, 1.0));
        // Within the lookahead: the goal itself.
        assert_eq!(map.subgoal(&features_at(&map, 2.5, 2.5, 0.0), &goal).unwrap(), None);
        // The route's heading.
        let config = WaypointConfig { heading: WaypointHeading::Travel, ..*map.config() };
        let travel = RouteMap::new(poses_of(&U, 1.0).view(), &PoseFeatureConfig::default(), &config).unwrap();
        let w = travel.subgoal(&features_at(&map, 0.5, 3.5, -2.0), &goal).unwrap().unwrap();
        assert_eq!(w, features_at(&map, 0.5, 1.5, -std::f64::consts::FRAC_PI_2));
        // No route: the goal itself.
        let apart = map_of(&[".#.", ".#.", ".#.", ".#."], 1.0);
        assert_eq!(apart.subgoal(&features_at(&apart, 0.5, 3.5, 0.0), &goal).unwrap(), None);
    }

    #[test]
    fn bad_input_is_refused() {
        let features = PoseFeatureConfig::default();
        let poses = poses_of(&U, 1.0);
        for (config, field) in [
            (WaypointConfig { cell_m: 0.0, ..WaypointConfig::default() }, "waypoints.cell_m"),
            (WaypointConfig { cell_m: f64::NAN, ..WaypointConfig::default() }, "waypoints.cell_m"),
            (WaypointConfig { lookahead_m: -1.0, ..WaypointConfig::default() }, "waypoints.lookahead_m"),
            (WaypointConfig { cell_m: 1e-6, ..WaypointConfig::default() }, "waypoints.cell_m"),
            (WaypointConfig { clearance_m: -0.1, ..WaypointConfig::default() }, "waypoints.clearance_m"),
            (WaypointConfig { clearance_m: f64::INFINITY, ..WaypointConfig::default() }, "waypoints.clearance_m"),
            (WaypointConfig { clearance_cost: f64::NAN, ..WaypointConfig::default() }, "waypoints.clearance_cost"),
            (WaypointConfig { clearance_cost: -1.0, ..WaypointConfig::default() }, "waypoints.clearance_cost"),
        ] {
            match RouteMap::new(poses.view(), &features, &config) {
                Err(Error::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{config:?}: {other:?}"),
            }
        }
        let config = WaypointConfig::default();
        assert!(matches!(
            RouteMap::new(Array2::<f32>::zeros((0, 3)).view(), &features, &config),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            RouteMap::new(Array2::<f32>::zeros((4, 2)).view(), &features, &config),
            Err(Error::Shape { .. })
        ));
        let mut bad = poses.clone();
        bad[[2, 1]] = f32::NAN;
        assert!(matches!(RouteMap::new(bad.view(), &features, &config), Err(Error::NonFinite { index: 7, .. })));
        let map = RouteMap::new(poses.view(), &features, &config).unwrap();
        assert!(matches!(map.subgoal(&[0.0; 3], &vec![0.0; map.dim()]), Err(Error::Shape { .. })));
        assert!(matches!(map.subgoal(&vec![0.0; map.dim()], &[0.0; 3]), Err(Error::Shape { .. })));
        let goal = vec![0.0; map.dim()];
        assert!(matches!(map.subgoal_on(&goal, &goal, &[0.0; 2]), Err(Error::Shape { .. })));
    }

    /// An agent that remembers the goal it was asked to act for.
    #[derive(Default)]
    struct Echo(RefCell<Vec<Vec<f32>>>);

    impl OfflineAgent for Echo {
        fn update(&mut self, _: &Batch, _: &mut dyn Rng) -> Result<Metrics> {
            Ok(Metrics::default())
        }
        fn act(&self, _: &[f32], goal: &[f32]) -> Result<Action> {
            self.0.borrow_mut().push(goal.to_vec());
            Ok(Action::default())
        }
        fn save(&self, _: &Path) -> Result<()> {
            Ok(())
        }
        fn load(&mut self, _: &Path) -> Result<()> {
            Ok(())
        }
        fn steps(&self) -> u64 {
            7
        }
    }

    #[test]
    fn a_guided_agent_acts_for_the_waypoint_of_its_latest_view() {
        let map = std::sync::Arc::new(map_of(&U, 1.5));
        let guided = Guided::new(Echo::default(), std::sync::Arc::clone(&map));
        let goal = features_at(&map, 2.5, 3.5, 1.0);
        // A stack of two views: the older one near the goal, the latest one far from it.
        let mut state = features_at(&map, 2.5, 2.5, 0.0);
        state.extend(features_at(&map, 0.5, 3.5, 0.0));
        guided.act(&state, &goal).unwrap();
        let mut near = features_at(&map, 0.5, 3.5, 0.0);
        near.extend(features_at(&map, 2.5, 2.5, 0.0));
        guided.act(&near, &goal).unwrap();
        // Another goal: its own routes, not the kept ones (from which the view is near).
        let other = features_at(&map, 0.5, 3.5, 2.0);
        guided.act(&near, &other).unwrap();
        assert_eq!(guided.steps(), 7);
        let asked = guided.into_inner().0.into_inner();
        assert_eq!(asked, vec![features_at(&map, 0.5, 1.5, 1.0), goal, features_at(&map, 2.5, 0.5, 2.0)]);
    }

    /// Bellman-Ford over the same graph: the cheapest routes, without a heap.
    fn relaxed(map: &RouteMap, to: usize) -> Vec<f64> {
        let mut dist = vec![f64::INFINITY; map.len()];
        dist[to] = 0.0;
        for _ in 0..map.len() {
            for i in 0..map.len() {
                for (n, step) in map.neighbours(i) {
                    dist[i] = dist[i].min(dist[n] + map.step_cost(i, n, step));
                }
            }
        }
        dist
    }

    proptest! {
        #[test]
        fn routes_are_the_shortest_and_waypoints_lie_on_them(
            free in proptest::collection::vec(proptest::bool::weighted(0.7), 6 * 7),
            to in 0usize..42,
            from in 0usize..42,
            lookahead in 0.1f64..6.0,
            clearance_m in 0.0f64..3.0,
            clearance_cost in 0.0f64..5.0,
        ) {
            let picture: Vec<String> = free
                .chunks(7)
                .map(|row| row.iter().map(|&f| if f { '.' } else { '#' }).collect())
                .collect();
            let picture: Vec<&str> = picture.iter().map(String::as_str).collect();
            prop_assume!(free.iter().any(|&f| f));
            let config = WaypointConfig { cell_m: 1.0, lookahead_m: lookahead, clearance_m, clearance_cost, ..WaypointConfig::default() };
            let map = RouteMap::new(poses_of(&picture, 1.0).view(), &PoseFeatureConfig::default(), &config).unwrap();
            let (to, from) = (to % map.len(), from % map.len());
            let dist = map.distances_to(to);
            let want = relaxed(&map, to);
            for (a, b) in dist.iter().zip(&want) {
                prop_assert!(a == b || (a - b).abs() < 1e-9, "{a} against {b}");
            }
            // A visited cell's centre is read back as that cell.
            let (x, y) = map.cell_centre(from);
            prop_assert_eq!(map.nearest_cell(&features_at(&map, x, y, 0.3)).unwrap(), from);
            if dist[from].is_finite() {
                let (w, travelled, cost) = map.walk(&dist, from, lookahead);
                prop_assert_eq!(w, map.along(&dist, from, lookahead));
                prop_assert!(dist[w] == 0.0 || travelled >= lookahead, "{travelled} short of {lookahead}");
                prop_assert!(travelled < lookahead + std::f64::consts::SQRT_2 + 1e-9, "{travelled} past {lookahead}");
                prop_assert!(dist[w] <= dist[from]);
                // The walk is on a cheapest route: what it cost is what the routes say it saves.
                prop_assert!((cost - (dist[from] - dist[w])).abs() < 1e-9, "{cost} against {}", dist[from] - dist[w]);
                // With the clearance off, a route's cost is its length.
                if clearance_m == 0.0 || clearance_cost == 0.0 {
                    prop_assert!((cost - travelled).abs() < 1e-9);
                }
            } else {
                prop_assert_eq!(map.along(&dist, from, lookahead), from);
            }
        }
    }
}
