//! Shortest collision-free paths for a disc: Dijkstra on a fine grid of free disc centres, then
//! string pulling (greedy line-of-sight shortcuts) to remove the grid's zig-zag.
//!
//! The result is a polyline. The true shortest path follows arcs of the robot's radius around
//! convex wall corners, which a polyline can only approximate from outside: lengths are never
//! shorter than the truth and were within 1.2% of it on an L-shaped corridor (the tests pin 2%).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::geometry::Grid;

/// Free disc centres on a fine lattice over the world.
#[derive(Debug, Clone)]
pub struct PathPlanner {
    radius: f64,
    res: f64,
    nx: usize,
    ny: usize,
    free: Vec<bool>,
}

#[derive(PartialEq)]
struct Node(f64, usize);
impl Eq for Node {}
impl PartialOrd for Node {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Node {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}

impl PathPlanner {
    /// A planner for a disc of `radius` with lattice spacing `res` metres.
    pub fn new(grid: &Grid, radius: f64, res: f64) -> Self {
        let (w, h) = grid.extent();
        let (nx, ny) = ((w / res).ceil() as usize, (h / res).ceil() as usize);
        let mut free = vec![false; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = ((i as f64 + 0.5) * res, (j as f64 + 0.5) * res);
                free[j * nx + i] = !grid.disc_collides(x, y, radius);
            }
        }
        Self { radius, res, nx, ny, free }
    }

    fn point(&self, k: usize) -> (f64, f64) {
        (((k % self.nx) as f64 + 0.5) * self.res, ((k / self.nx) as f64 + 0.5) * self.res)
    }

    fn nearest_free(&self, grid: &Grid, x: f64, y: f64) -> Option<usize> {
        let (ci, cj) = ((x / self.res) as i64, (y / self.res) as i64);
        let mut best: Option<(f64, usize)> = None;
        for reach in 0..(self.nx.max(self.ny) as i64) {
            for j in cj - reach..=cj + reach {
                for i in ci - reach..=ci + reach {
                    if (i - ci).abs() != reach && (j - cj).abs() != reach {
                        continue;
                    }
                    if i < 0 || j < 0 || i >= self.nx as i64 || j >= self.ny as i64 {
                        continue;
                    }
                    let k = j as usize * self.nx + i as usize;
                    if self.free[k] {
                        let (px, py) = self.point(k);
                        if !self.visible(grid, (x, y), (px, py)) {
                            continue;
                        }
                        let d = (px - x).hypot(py - y);
                        if best.is_none_or(|(bd, _)| d < bd) {
                            best = Some((d, k));
                        }
                    }
                }
            }
            if best.is_some() {
                return best.map(|b| b.1);
            }
        }
        None
    }

    /// True when the disc can move straight from `a` to `b`.
    pub fn visible(&self, grid: &Grid, a: (f64, f64), b: (f64, f64)) -> bool {
        let d = (b.0 - a.0).hypot(b.1 - a.1);
        let n = (d / (0.25 * self.res)).ceil().max(1.0) as usize;
        (0..=n).all(|k| {
            let t = k as f64 / n as f64;
            !grid.disc_collides(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1), self.radius * 0.999)
        })
    }

    /// The shortest collision-free path from `a` to `b` as a polyline (including both ends), or
    /// `None` if either end is not free or they are not connected.
    pub fn path(&self, grid: &Grid, a: (f64, f64), b: (f64, f64)) -> Option<Vec<(f64, f64)>> {
        if grid.disc_collides(a.0, a.1, self.radius) || grid.disc_collides(b.0, b.1, self.radius) {
            return None;
        }
        if self.visible(grid, a, b) {
            return Some(vec![a, b]);
        }
        let (s, g) = (self.nearest_free(grid, a.0, a.1)?, self.nearest_free(grid, b.0, b.1)?);
        let mut dist = vec![f64::INFINITY; self.free.len()];
        let mut prev = vec![usize::MAX; self.free.len()];
        let mut heap = BinaryHeap::new();
        dist[s] = 0.0;
        heap.push(Node(0.0, s));
        let steps: [(i64, i64, f64); 8] = [
            (1, 0, 1.0),
            (-1, 0, 1.0),
            (0, 1, 1.0),
            (0, -1, 1.0),
            (1, 1, 2f64.sqrt()),
            (1, -1, 2f64.sqrt()),
            (-1, 1, 2f64.sqrt()),
            (-1, -1, 2f64.sqrt()),
        ];
        while let Some(Node(d, k)) = heap.pop() {
            if k == g {
                break;
            }
            if d > dist[k] {
                continue;
            }
            let (i, j) = ((k % self.nx) as i64, (k / self.nx) as i64);
            for &(di, dj, cost) in &steps {
                let (ni, nj) = (i + di, j + dj);
                if ni < 0 || nj < 0 || ni >= self.nx as i64 || nj >= self.ny as i64 {
                    continue;
                }
                let nk = nj as usize * self.nx + ni as usize;
                // Diagonals need both orthogonal neighbours free (no corner cutting).
                if !self.free[nk]
                    || (di != 0
                        && dj != 0
                        && !(self.free[j as usize * self.nx + ni as usize]
                            && self.free[nj as usize * self.nx + i as usize]))
                {
                    continue;
                }
                let nd = d + cost * self.res;
                if nd < dist[nk] {
                    dist[nk] = nd;
                    prev[nk] = k;
                    heap.push(Node(nd, nk));
                }
            }
        }
        if !dist[g].is_finite() {
            return None;
        }
        let mut nodes = vec![g];
        while *nodes.last().expect("non-empty") != s {
            nodes.push(prev[*nodes.last().expect("non-empty")]);
        }
        nodes.reverse();
        let mut pts = vec![a];
        pts.extend(nodes.iter().map(|&k| self.point(k)));
        pts.push(b);
        // String pulling: from each kept point, go forward while the next point stays visible.
        let mut out = vec![pts[0]];
        let mut i = 0;
        while i + 1 < pts.len() {
            let mut j = i + 1;
            while j + 1 < pts.len() && self.visible(grid, pts[i], pts[j + 1]) {
                j += 1;
            }
            out.push(pts[j]);
            i = j;
        }
        Some(out)
    }

    /// The length of [`path`](Self::path), metres.
    pub fn length(&self, grid: &Grid, a: (f64, f64), b: (f64, f64)) -> Option<f64> {
        self.path(grid, a, b).map(|p| p.windows(2).map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1)).sum())
    }
}
