//! Grid geometry: world/cell conversion, disc collision with sliding, and ray casting (DDA).
//!
//! World frame: x east, y north, metres; yaw counter-clockwise from +x. Cell (row, col) of a
//! layout with R rows covers x in [col s, (col + 1) s] and y in [(R - 1 - row) s, (R - row) s].

use super::layout::Layout;

/// Which face of a wall cell a ray hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Face {
    /// The face looking north (+y).
    North = 0,
    /// The face looking east (+x).
    East = 1,
    /// The face looking south (-y).
    South = 2,
    /// The face looking west (-x).
    West = 3,
}

/// A ray's first wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the ray, metres.
    pub distance: f64,
    /// The wall cell (row, col).
    pub cell: (usize, usize),
    /// The face hit.
    pub face: Face,
    /// Position along the face in [0, 1), left to right as seen facing the wall.
    pub u: f64,
}

/// The world geometry of a layout with square cells of `cell_m` metres.
#[derive(Debug, Clone)]
pub struct Grid {
    layout: Layout,
    cell_m: f64,
}

impl Grid {
    /// A grid over `layout`.
    pub fn new(layout: Layout, cell_m: f64) -> Self {
        Self { layout, cell_m }
    }

    /// The layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// The cell size, metres.
    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    /// The centre of cell (row, col), world metres.
    pub fn cell_center(&self, row: usize, col: usize) -> (f64, f64) {
        let s = self.cell_m;
        ((col as f64 + 0.5) * s, (self.layout.rows() as f64 - 1.0 - row as f64 + 0.5) * s)
    }

    /// The (row, col) holding world point (x, y), as signed values (may be outside the grid).
    pub fn cell_of(&self, x: f64, y: f64) -> (i64, i64) {
        let s = self.cell_m;
        (self.layout.rows() as i64 - 1 - (y / s).floor() as i64, (x / s).floor() as i64)
    }

    /// World width and height, metres.
    pub fn extent(&self) -> (f64, f64) {
        (self.layout.cols() as f64 * self.cell_m, self.layout.rows() as f64 * self.cell_m)
    }

    /// True when a disc of `radius` at (x, y) overlaps a wall (touching is allowed).
    pub fn disc_collides(&self, x: f64, y: f64, radius: f64) -> bool {
        let s = self.cell_m;
        let (c0, c1) = (((x - radius) / s).floor() as i64, ((x + radius) / s).floor() as i64);
        let (j0, j1) = (((y - radius) / s).floor() as i64, ((y + radius) / s).floor() as i64);
        let rows = self.layout.rows() as i64;
        for j in j0..=j1 {
            for c in c0..=c1 {
                if !self.layout.is_wall_i(rows - 1 - j, c) {
                    continue;
                }
                let (lx, hx) = (c as f64 * s, (c + 1) as f64 * s);
                let (ly, hy) = (j as f64 * s, (j + 1) as f64 * s);
                let (px, py) = (x.clamp(lx, hx), y.clamp(ly, hy));
                if (x - px).powi(2) + (y - py).powi(2) < radius * radius {
                    return true;
                }
            }
        }
        false
    }

    /// The clearance of a disc centre: the distance from (x, y) to the nearest wall cell.
    pub fn clearance(&self, x: f64, y: f64) -> f64 {
        let s = self.cell_m;
        let (cx, cy) = ((x / s).floor() as i64, (y / s).floor() as i64);
        let rows = self.layout.rows() as i64;
        let mut best = f64::INFINITY;
        for reach in 0..=(self.layout.rows().max(self.layout.cols()) as i64) {
            for j in cy - reach..=cy + reach {
                for c in cx - reach..=cx + reach {
                    if (j - cy).abs() != reach && (c - cx).abs() != reach {
                        continue;
                    }
                    if self.layout.is_wall_i(rows - 1 - j, c) {
                        let (px, py) =
                            (x.clamp(c as f64 * s, (c + 1) as f64 * s), y.clamp(j as f64 * s, (j + 1) as f64 * s));
                        best = best.min(((x - px).powi(2) + (y - py).powi(2)).sqrt());
                    }
                }
            }
            if best <= reach as f64 * s {
                break;
            }
        }
        best
    }

    /// Moves a disc by (dx, dy), sliding along walls: the motion is split into sub-steps of at
    /// most a quarter radius, each applied per axis, and an axis move that would overlap a wall is
    /// shortened by bisection to the last free position. The result never overlaps a wall if the
    /// start does not.
    pub fn move_disc(&self, (x, y): (f64, f64), (dx, dy): (f64, f64), radius: f64) -> (f64, f64) {
        let steps = ((dx.abs().max(dy.abs())) / (0.25 * radius)).ceil().max(1.0) as usize;
        let (sx, sy) = (dx / steps as f64, dy / steps as f64);
        let (mut x, mut y) = (x, y);
        for _ in 0..steps {
            x = self.slide_axis(x, y, sx, radius, true);
            y = self.slide_axis(x, y, sy, radius, false);
        }
        (x, y)
    }

    fn slide_axis(&self, x: f64, y: f64, d: f64, radius: f64, along_x: bool) -> f64 {
        if d == 0.0 {
            return if along_x { x } else { y };
        }
        let at = |t: f64| if along_x { (x + t * d, y) } else { (x, y + t * d) };
        let (fx, fy) = at(1.0);
        if !self.disc_collides(fx, fy, radius) {
            return if along_x { fx } else { fy };
        }
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..12 {
            let mid = 0.5 * (lo + hi);
            let (mx, my) = at(mid);
            if self.disc_collides(mx, my, radius) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let (lx, ly) = at(lo);
        if along_x { lx } else { ly }
    }

    /// The first wall along the ray from (x, y) at world angle `angle`, within `max_m`.
    pub fn raycast(&self, x: f64, y: f64, angle: f64, max_m: f64) -> Option<Hit> {
        let s = self.cell_m;
        let rows = self.layout.rows() as i64;
        let (gx, gy) = (x / s, y / s);
        let (dx, dy) = (angle.cos(), angle.sin());
        let (mut c, mut j) = (gx.floor() as i64, gy.floor() as i64);
        if self.layout.is_wall_i(rows - 1 - j, c) {
            return Some(Hit {
                distance: 0.0,
                cell: ((rows - 1 - j).max(0) as usize, c.max(0) as usize),
                face: Face::North,
                u: 0.0,
            });
        }
        let delta_x = if dx == 0.0 { f64::INFINITY } else { (1.0 / dx).abs() };
        let delta_y = if dy == 0.0 { f64::INFINITY } else { (1.0 / dy).abs() };
        let (step_x, mut side_x) =
            if dx < 0.0 { (-1, (gx - c as f64) * delta_x) } else { (1, (c as f64 + 1.0 - gx) * delta_x) };
        let (step_y, mut side_y) =
            if dy < 0.0 { (-1, (gy - j as f64) * delta_y) } else { (1, (j as f64 + 1.0 - gy) * delta_y) };
        let max_t = max_m / s;
        loop {
            let (t, vertical) = if side_x < side_y {
                let t = side_x;
                side_x += delta_x;
                c += step_x;
                (t, true)
            } else {
                let t = side_y;
                side_y += delta_y;
                j += step_y;
                (t, false)
            };
            if t > max_t {
                return None;
            }
            let row = rows - 1 - j;
            if self.layout.is_wall_i(row, c) {
                let (hx, hy) = (gx + t * dx, gy + t * dy);
                let (face, u) = if vertical {
                    if step_x > 0 { (Face::West, 1.0 - hy.rem_euclid(1.0)) } else { (Face::East, hy.rem_euclid(1.0)) }
                } else if step_y > 0 {
                    (Face::South, hx.rem_euclid(1.0))
                } else {
                    (Face::North, 1.0 - hx.rem_euclid(1.0))
                };
                let cell = (row.max(0) as usize, c.max(0) as usize);
                return Some(Hit { distance: t * s, cell, face, u: u.min(0.999_999) });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room() -> Grid {
        Grid::new(Layout::parse("room", "#####\n#...#\n#...#\n#...#\n#####\n").unwrap(), 1.0)
    }

    #[test]
    fn raycasts_in_a_room() {
        let g = room();
        // Centre of the room is (2.5, 2.5); the inner walls are at x = 1, x = 4, y = 1, y = 4.
        let h = g.raycast(2.5, 2.5, 0.0, 10.0).unwrap();
        assert!((h.distance - 1.5).abs() < 1e-12 && h.face == Face::West, "{h:?}");
        let h = g.raycast(2.5, 2.5, std::f64::consts::PI, 10.0).unwrap();
        assert!((h.distance - 1.5).abs() < 1e-12 && h.face == Face::East, "{h:?}");
        let h = g.raycast(2.5, 2.5, std::f64::consts::FRAC_PI_2, 10.0).unwrap();
        assert!((h.distance - 1.5).abs() < 1e-12 && h.face == Face::South, "{h:?}");
        let h = g.raycast(2.5, 2.5, -std::f64::consts::FRAC_PI_2, 10.0).unwrap();
        assert!((h.distance - 1.5).abs() < 1e-12 && h.face == Face::North, "{h:?}");
        let h = g.raycast(2.5, 2.5, std::f64::consts::FRAC_PI_4, 10.0).unwrap();
        assert!((h.distance - 1.5 * 2f64.sqrt()).abs() < 1e-9, "{h:?}");
        assert!(g.raycast(2.5, 2.5, 0.0, 1.0).is_none());
    }

    #[test]
    fn discs_slide_and_never_enter_walls() {
        let g = room();
        assert!(!g.disc_collides(2.5, 2.5, 0.2));
        assert!(g.disc_collides(1.1, 2.5, 0.2));
        assert!(!g.disc_collides(1.2, 2.5, 0.2), "touching is allowed");
        // Drive diagonally into the west wall: x stops at the wall, y keeps moving.
        let (x, y) = g.move_disc((2.0, 2.0), (-3.0, 0.5), 0.2);
        assert!((x - 1.2).abs() < 1e-3, "{x}");
        assert!((y - 2.5).abs() < 1e-9, "{y}");
        assert!(!g.disc_collides(x, y, 0.2));
        assert!((g.clearance(2.5, 2.5) - 1.5).abs() < 1e-12);
        assert!((g.clearance(1.3, 1.3) - 0.3).abs() < 1e-12);
    }
}
