//! Seeded layouts nobody tuned to: rooms joined by doors, and mazes, of a given size.
//!
//! A layout is named by `random:KIND:SEED` or `random:KIND:SEED:ROWSxCOLS` (cells, walls
//! included), with KIND `rooms` or `maze`; the same name always gives the same layout. Every
//! generated layout is enclosed, connected (every free cell reachable from every other) and has
//! a start cell.
//!
//! - **rooms**: the interior is cut into a grid of rooms by one-cell walls; the rooms are joined
//!   along a random spanning tree by doors one or two cells wide, plus a door for about one in
//!   four of the remaining walls between neighbours (so some places have two routes), and about
//!   one room in two holds a pillar.
//! - **maze**: a depth-first maze of one-cell corridors on the odd cells, with about one wall in
//!   eight between corridors opened again (loops, so the shortest route is not the only one).
//!
//! ```
//! use minav_robots::sim::Layout;
//!
//! let a = Layout::builtin_or_file("random:rooms:7").unwrap();
//! assert_eq!(a.to_text(), Layout::builtin_or_file("random:rooms:7").unwrap().to_text());
//! let maze = Layout::builtin_or_file("random:maze:3:21x31").unwrap();
//! assert_eq!((maze.rows(), maze.cols()), (21, 31));
//! ```

use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};

use super::layout::{Layout, LayoutError};

/// The kinds of generated layout.
pub const KINDS: [&str; 2] = ["rooms", "maze"];

/// The size of a generated layout when its name gives none: about `standard`'s (11 x 15).
pub const DEFAULT_SIZE: (usize, usize) = (11, 15);

/// The layout a `random:KIND:SEED[:ROWSxCOLS]` name stands for, or `None` for a name that does
/// not start with `random:`.
///
/// # Errors
///
/// A [`LayoutError`] for an unknown kind, a seed that is not a number, or a size under 7 x 7 or
/// over 201 x 201.
pub fn named(name: &str) -> Option<Result<Layout, LayoutError>> {
    let rest = name.strip_prefix("random:")?;
    let err = |reason: String| LayoutError { source_name: name.into(), line: 0, column: 0, reason };
    let parts: Vec<&str> = rest.split(':').collect();
    let usage = "expected random:KIND:SEED or random:KIND:SEED:ROWSxCOLS, KIND rooms or maze";
    let (kind, seed, size) = match parts[..] {
        [kind, seed] => (kind, seed, None),
        [kind, seed, size] => (kind, seed, Some(size)),
        _ => return Some(Err(err(usage.into()))),
    };
    let Ok(seed) = seed.parse::<u64>() else {
        return Some(Err(err(format!("seed {seed:?} is not a number; {usage}"))));
    };
    let size = match size {
        None => DEFAULT_SIZE,
        Some(s) => {
            let parsed = s.split_once(['x', 'X']).and_then(|(r, c)| Some((r.parse().ok()?, c.parse().ok()?)));
            match parsed {
                Some((r, c)) if (7..=201).contains(&r) && (7..=201).contains(&c) => (r, c),
                _ => return Some(Err(err(format!("size {s:?}: expected ROWSxCOLS, each from 7 to 201")))),
            }
        }
    };
    let text = match kind {
        "rooms" => rooms(size, seed),
        "maze" => maze(size, seed),
        other => return Some(Err(err(format!("unknown kind {other:?}: the kinds are {}", KINDS.join(", "))))),
    };
    Some(Layout::parse(name, &text))
}

/// A grid of cells, all wall to begin with.
struct Cells {
    rows: usize,
    cols: usize,
    wall: Vec<bool>,
}

impl Cells {
    fn walls(rows: usize, cols: usize) -> Self {
        Self { rows, cols, wall: vec![true; rows * cols] }
    }

    fn open(&mut self, r: usize, c: usize) {
        if r > 0 && c > 0 && r + 1 < self.rows && c + 1 < self.cols {
            self.wall[r * self.cols + c] = false;
        }
    }

    fn is_wall(&self, r: usize, c: usize) -> bool {
        self.wall[r * self.cols + c]
    }

    /// The text of the cells with a start at a random free cell.
    fn text(&self, rng: &mut impl rand::Rng) -> String {
        let free: Vec<usize> = (0..self.wall.len()).filter(|&i| !self.wall[i]).collect();
        let start = free[rng.random_range(0..free.len())];
        let mut out = String::with_capacity(self.rows * (self.cols + 1));
        for r in 0..self.rows {
            for c in 0..self.cols {
                let i = r * self.cols + c;
                out.push(if i == start {
                    'S'
                } else if self.wall[i] {
                    '#'
                } else {
                    '.'
                });
            }
            out.push('\n');
        }
        out
    }
}

fn rng_of(kind: u64, seed: u64) -> rand::rngs::ChaCha8Rng {
    rand::rngs::ChaCha8Rng::seed_from_u64(seed ^ kind.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// Where the walls between rooms go along one axis of `n` cells: the room spans between them,
/// each at least 3 cells wide.
fn splits(n: usize, rooms: usize, rng: &mut impl rand::Rng) -> Vec<usize> {
    // Interior cells 1..n-1; `rooms` spans separated by one-cell walls.
    let interior = n - 2;
    let mut widths = vec![3; rooms];
    let mut spare = interior - (rooms * 3 + (rooms - 1));
    while spare > 0 {
        let k = rng.random_range(0..rooms);
        widths[k] += 1;
        spare -= 1;
    }
    let mut at = 1;
    let mut walls = Vec::new();
    for w in &widths[..rooms - 1] {
        at += w;
        walls.push(at);
        at += 1;
    }
    walls
}

/// Rooms joined by doors, in a `rows` x `cols` grid.
fn rooms((rows, cols): (usize, usize), seed: u64) -> String {
    let mut rng = rng_of(1, seed);
    // As many rooms as fit at 4 cells or more each way (3 inside plus a wall), at most 4 x 4.
    // Two or more each way where two fit.
    let fit = |n: usize| ((n - 1) / 4).clamp(1, 4);
    let mut count = |n: usize| rng.random_range(fit(n).min(2)..=fit(n));
    let (nr, nc) = (count(rows), count(cols));
    let (wr, wc) = (splits(rows, nr, &mut rng), splits(cols, nc, &mut rng));
    let mut cells = Cells::walls(rows, cols);
    for r in 1..rows - 1 {
        for c in 1..cols - 1 {
            if !wr.contains(&r) && !wc.contains(&c) {
                cells.open(r, c);
            }
        }
    }
    // The room (i, j) spans rows bounds(i) and columns bounds(j).
    let bounds = |walls: &[usize], n: usize, i: usize| {
        let lo = if i == 0 { 1 } else { walls[i - 1] + 1 };
        let hi = if i == walls.len() { n - 2 } else { walls[i] - 1 };
        (lo, hi)
    };
    // Every wall between neighbouring rooms, shuffled; a spanning tree of doors over them (union
    // find), then a door in about a quarter of the rest.
    let mut joins: Vec<((usize, usize), (usize, usize))> = Vec::new();
    for i in 0..nr {
        for j in 0..nc {
            if i + 1 < nr {
                joins.push(((i, j), (i + 1, j)));
            }
            if j + 1 < nc {
                joins.push(((i, j), (i, j + 1)));
            }
        }
    }
    joins.shuffle(&mut rng);
    let mut parent: Vec<usize> = (0..nr * nc).collect();
    fn root(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for ((i, j), (k, l)) in joins {
        let (a, b) = (root(&mut parent, i * nc + j), root(&mut parent, k * nc + l));
        let door = a != b || rng.random_bool(0.25);
        if !door {
            continue;
        }
        parent[a] = b;
        let width = rng.random_range(1..=2);
        if i != k {
            // A door in the horizontal wall between rows: along the shared columns.
            let (lo, hi) = bounds(&wc, cols, j);
            let at = rng.random_range(lo..=hi + 1 - width);
            for c in at..at + width {
                cells.open(wr[i], c);
            }
        } else {
            let (lo, hi) = bounds(&wr, rows, i);
            let at = rng.random_range(lo..=hi + 1 - width);
            for r in at..at + width {
                cells.open(r, wc[j]);
            }
        }
    }
    // A pillar in about half the rooms big enough to walk round one (5 x 5 or more inside): a
    // wall cell at least two cells from the room's walls, so no door is blocked.
    for i in 0..nr {
        for j in 0..nc {
            let ((r0, r1), (c0, c1)) = (bounds(&wr, rows, i), bounds(&wc, cols, j));
            if r1 - r0 >= 4 && c1 - c0 >= 4 && rng.random_bool(0.5) {
                let (r, c) = (rng.random_range(r0 + 2..=r1 - 2), rng.random_range(c0 + 2..=c1 - 2));
                cells.wall[r * cols + c] = true;
            }
        }
    }
    cells.text(&mut rng)
}

/// A maze of one-cell corridors with a few loops, in a `rows` x `cols` grid.
fn maze((rows, cols): (usize, usize), seed: u64) -> String {
    let mut rng = rng_of(2, seed);
    let mut cells = Cells::walls(rows, cols);
    // Corridor cells at odd (row, column) below the last odd index that leaves a border wall.
    let (mr, mc) = ((rows - 2).div_ceil(2), (cols - 2).div_ceil(2));
    let at = |i: usize, j: usize| (2 * i + 1, 2 * j + 1);
    let inside = |i: usize, j: usize| at(i, j).0 < rows - 1 && at(i, j).1 < cols - 1;
    let mut seen = vec![false; mr * mc];
    let mut stack = vec![(0usize, 0usize)];
    seen[0] = true;
    cells.open(1, 1);
    while let Some(&(i, j)) = stack.last() {
        let mut next: Vec<(usize, usize)> = [(i.wrapping_sub(1), j), (i + 1, j), (i, j.wrapping_sub(1)), (i, j + 1)]
            .into_iter()
            .filter(|&(a, b)| a < mr && b < mc && inside(a, b) && !seen[a * mc + b])
            .collect();
        if next.is_empty() {
            stack.pop();
            continue;
        }
        next.shuffle(&mut rng);
        let (a, b) = next[0];
        seen[a * mc + b] = true;
        let ((r0, c0), (r1, c1)) = (at(i, j), at(a, b));
        cells.open((r0 + r1) / 2, (c0 + c1) / 2);
        cells.open(r1, c1);
        stack.push((a, b));
    }
    // Loops: open about one in eight of the walls that separate two corridor cells.
    for r in 1..rows - 1 {
        for c in 1..cols - 1 {
            let between_rows = r % 2 == 0 && c % 2 == 1 && !cells.is_wall(r - 1, c) && !cells.is_wall(r + 1, c);
            let between_cols = r % 2 == 1 && c % 2 == 0 && !cells.is_wall(r, c - 1) && !cells.is_wall(r, c + 1);
            if cells.is_wall(r, c) && (between_rows || between_cols) && rng.random_bool(0.125) {
                cells.open(r, c);
            }
        }
    }
    cells.text(&mut rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Free cells reachable from the start, by 4-neighbour flood fill.
    fn reachable(l: &Layout) -> usize {
        let (r, c) = l.start().unwrap();
        let mut seen = vec![false; l.rows() * l.cols()];
        let mut todo = vec![(r, c)];
        seen[r * l.cols() + c] = true;
        let mut n = 0;
        while let Some((r, c)) = todo.pop() {
            n += 1;
            for (a, b) in [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)] {
                if !l.is_wall(a, b) && !seen[a * l.cols() + b] {
                    seen[a * l.cols() + b] = true;
                    todo.push((a, b));
                }
            }
        }
        n
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]
        /// Every generated layout parses (so it is enclosed), has a start, is connected, has the
        /// size asked for, and reads back the same from its name.
        #[test]
        fn every_generated_layout_is_connected_and_has_a_start(
            kind in prop::sample::select(KINDS.to_vec()),
            seed in any::<u64>(),
            rows in 7usize..40,
            cols in 7usize..40,
        ) {
            let name = format!("random:{kind}:{seed}:{rows}x{cols}");
            let l = named(&name).unwrap().unwrap();
            prop_assert_eq!((l.rows(), l.cols()), (rows, cols));
            prop_assert!(l.start().is_some());
            let free = l.free_cells().len();
            prop_assert!(free >= 9, "{} free cells:\n{}", free, l.to_text());
            prop_assert_eq!(reachable(&l), free, "not connected:\n{}", l.to_text());
            prop_assert_eq!(named(&name).unwrap().unwrap().to_text(), l.to_text());
        }
    }

    /// The simulator drives in every generated layout: it starts at the start cell, and the
    /// evaluation finds its start/goal pairs there.
    #[test]
    fn the_simulator_and_the_evaluation_take_generated_layouts() {
        use crate::sim::eval::{EvalConfig, sample_pairs};
        use crate::sim::{SimConfig, SimRobot};
        for kind in KINDS {
            for seed in 0..8 {
                let layout = format!("random:{kind}:{seed}");
                let sim = SimRobot::new(SimConfig { layout: layout.clone(), ..SimConfig::default() }).unwrap();
                let pairs = sample_pairs(&sim, &EvalConfig { episodes: 20, ..EvalConfig::default() }).unwrap();
                assert_eq!(pairs.len(), 20, "{layout}");
                assert!(pairs.iter().all(|p| p.shortest_path_m.is_finite() && p.shortest_path_m > 0.0), "{layout}");
            }
        }
    }

    #[test]
    fn the_kinds_differ_and_seeds_differ_and_bad_names_say_why() {
        let text = |n: &str| named(n).unwrap().unwrap().to_text();
        assert_ne!(text("random:rooms:1"), text("random:rooms:2"));
        assert_ne!(text("random:rooms:1"), text("random:maze:1"));
        let rooms = named("random:rooms:4").unwrap().unwrap();
        assert_eq!((rooms.rows(), rooms.cols()), DEFAULT_SIZE);
        // Rooms hold open space; a maze's corridors are one cell wide, so no 2 x 2 block is free.
        let open_2x2 = |l: &Layout| {
            (1..l.rows() - 2).any(|r| {
                (1..l.cols() - 2)
                    .any(|c| [(r, c), (r + 1, c), (r, c + 1), (r + 1, c + 1)].iter().all(|&(a, b)| !l.is_wall(a, b)))
            })
        };
        assert!(open_2x2(&rooms));
        assert!(named("random:maze:4:15x21").unwrap().unwrap().free_cells().len() > 60);
        assert!(named("simple").is_none());
        for (bad, says) in [
            ("random:rooms", "expected random:KIND:SEED"),
            ("random:caves:1", "unknown kind"),
            ("random:maze:x", "not a number"),
            ("random:maze:1:5x9", "from 7 to 201"),
            ("random:maze:1:9by9", "ROWSxCOLS"),
        ] {
            let e = named(bad).unwrap().unwrap_err().to_string();
            assert!(e.contains(says) && e.contains(bad), "{bad}: {e}");
        }
    }
}
