//! How much of a layout's free space an exploration has been to, against the time it took.
//!
//! The free space is cut into square patches (`patch_m` on a side, aligned with the cells); a
//! patch is *reachable* when the robot's disc fits at its centre, and *visited* once the robot's
//! centre has been inside it. With `patch_m` equal to the cell size a patch is a free cell of the
//! layout; finer patches tell an exploration that crossed a room from one that went into its
//! corners.
//!
//! ```
//! use minav_robots::sim::{Grid, Layout};
//! use minav_robots::sim::coverage::coverage_curve;
//!
//! let grid = Grid::new(Layout::builtin("simple").unwrap(), 1.0);
//! // One sample at time 0 s in the centre of a cell, one 3600 s later a cell to the east.
//! let (x, y) = grid.cell_center(1, 2);
//! let curve = coverage_curve(&grid, 0.2, 1.0, &[(0.0, x, y), (3600.0, x + 1.0, y)], &[60.0, 3600.0]).unwrap();
//! assert_eq!((curve[0].visited, curve[1].visited), (1, 2));
//! assert_eq!(curve[0].reachable, grid.layout().free_cells().len());
//! ```

use std::path::Path;

use minav_core::recording::RecordingReader;
use minav_core::{Error, Result};

use super::geometry::Grid;

/// The coverage at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoverageAt {
    /// Seconds since the first sample.
    pub time_s: f64,
    /// Reachable patches visited by then.
    pub visited: usize,
    /// Reachable patches in the layout.
    pub reachable: usize,
}

impl CoverageAt {
    /// The visited share of the reachable patches, 0 to 1.
    pub fn fraction(&self) -> f64 {
        if self.reachable == 0 { 0.0 } else { self.visited as f64 / self.reachable as f64 }
    }
}

/// The coverage of the free space at each of `marks_s` (seconds since the first sample, in
/// increasing order) by the samples `(time_s, x, y)` of the robot's centre, in time order: at
/// each mark, how many of the reachable patches ([module docs](self)) the samples up to that
/// time fell in. Samples outside the reachable patches (a centre over a wall's edge) count for
/// nothing.
///
/// # Errors
///
/// [`Error::InvalidConfig`] for a `radius_m` that is not finite and positive, a `patch_m` that
/// does not divide the cell size into a whole number of patches, marks out of order, or a
/// sample that goes back in time; [`Error::NonFinite`] for a sample that is not finite.
pub fn coverage_curve(
    grid: &Grid,
    radius_m: f64,
    patch_m: f64,
    samples: &[(f64, f64, f64)],
    marks_s: &[f64],
) -> Result<Vec<CoverageAt>> {
    if !(radius_m.is_finite() && radius_m > 0.0) {
        return Err(Error::config("radius_m", radius_m, "must be finite and > 0"));
    }
    let per_cell = grid.cell_m() / patch_m;
    if !(patch_m.is_finite() && patch_m > 0.0 && per_cell >= 1.0 && (per_cell - per_cell.round()).abs() < 1e-9) {
        let reason = format!("must divide the cell size ({} m) into a whole number of patches", grid.cell_m());
        return Err(Error::config("patch_m", patch_m, reason));
    }
    if let Some(w) = marks_s.windows(2).find(|w| w[0].partial_cmp(&w[1]).is_none_or(std::cmp::Ordering::is_gt)) {
        return Err(Error::config("marks_s", w, "must be in increasing order"));
    }
    let (width_m, height_m) = grid.extent();
    let (nx, ny) = ((width_m / patch_m).round() as usize, (height_m / patch_m).round() as usize);
    let centre = |i: usize| (i as f64 + 0.5) * patch_m;
    let reachable: Vec<bool> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        // A centre inside a wall cell overlaps it, so the disc test alone rules walls out.
        .map(|(i, j)| !grid.disc_collides(centre(i), centre(j), radius_m))
        .collect();
    let total = reachable.iter().filter(|&&r| r).count();
    let mut seen = vec![false; reachable.len()];
    let (mut visited, mut out) = (0, Vec::with_capacity(marks_s.len()));
    let mut marks = marks_s.iter().copied().peekable();
    let t0 = samples.first().map_or(0.0, |s| s.0);
    let mut last_t = f64::NEG_INFINITY;
    for (k, &(t, x, y)) in samples.iter().enumerate() {
        if !(t.is_finite() && x.is_finite() && y.is_finite()) {
            return Err(Error::NonFinite { what: "coverage samples (time, x, y)".into(), index: k });
        }
        if t < last_t {
            let reason = format!("must be in time order; sample {k} goes back from {last_t} s to {t} s");
            return Err(Error::config("samples", (t, x, y), reason));
        }
        last_t = t;
        while let Some(mark) = marks.next_if(|&m| m < t - t0) {
            out.push(CoverageAt { time_s: mark, visited, reachable: total });
        }
        if x < 0.0 || y < 0.0 {
            continue;
        }
        let (i, j) = ((x / patch_m).floor() as usize, (y / patch_m).floor() as usize);
        if i < nx && j < ny && reachable[j * nx + i] && !seen[j * nx + i] {
            seen[j * nx + i] = true;
            visited += 1;
        }
    }
    out.extend(marks.map(|mark| CoverageAt { time_s: mark, visited, reachable: total }));
    Ok(out)
}

/// The samples [`coverage_curve`] takes from a recording: each record's time and the robot's
/// centre, the true pose where the record carries one beside its odometry (a drifting
/// simulator), else the recorded pose.
///
/// # Errors
///
/// The recording's read errors; [`Error::Inconsistent`] for a record without a pose.
pub fn recording_samples(recording: &Path) -> Result<Vec<(f64, f64, f64)>> {
    let mut out = Vec::new();
    for (k, record) in RecordingReader::open(recording)?.records().enumerate() {
        let r = record?;
        let Some(p) = r.true_pose.or(r.pose) else {
            return Err(Error::Inconsistent {
                path: recording.to_path_buf(),
                field: "pose".into(),
                reason: format!("record {k} has no pose: coverage is measured over the recorded poses"),
            });
        };
        out.push((r.timestamp_s, p.x, p.y));
    }
    Ok(out)
}

/// The marks a report of an exploration of `duration_s` gives: 1, 2, 4, 8, ... hours up to
/// it, and its end.
pub fn doubling_hours(duration_s: f64) -> Vec<f64> {
    let mut marks: Vec<f64> =
        std::iter::successors(Some(3600.0), |m| Some(m * 2.0)).take_while(|&m| m < duration_s).collect();
    if duration_s.is_finite() && duration_s > 0.0 {
        marks.push(duration_s);
    }
    marks
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;
    use crate::sim::Layout;

    fn grid(name: &str) -> Grid {
        Grid::new(Layout::builtin_or_file(name).unwrap(), 1.0)
    }

    #[test]
    fn a_tour_of_every_free_cell_covers_them_all_and_only_at_the_end() {
        let g = grid("standard");
        let cells = g.layout().free_cells();
        let samples: Vec<_> = cells
            .iter()
            .enumerate()
            .map(|(k, &(r, c))| {
                let (x, y) = g.cell_center(r, c);
                (k as f64, x, y)
            })
            .collect();
        let n = cells.len();
        let curve = coverage_curve(&g, 0.2, 1.0, &samples, &[0.0, (n / 2) as f64, n as f64]).unwrap();
        assert_eq!(curve.iter().map(|c| c.visited).collect::<Vec<_>>(), [1, n / 2 + 1, n]);
        assert!(curve.iter().all(|c| c.reachable == n));
        assert_eq!(curve[2].fraction(), 1.0);
        // Four patches a cell: a tour of the centres is at one corner of each cell's four.
        let fine = coverage_curve(&g, 0.2, 0.5, &samples, &[n as f64]).unwrap()[0];
        assert_eq!(fine.visited, n);
        assert!(fine.reachable > n && fine.reachable <= 4 * n, "{fine:?}");
    }

    #[test]
    fn bad_arguments_say_which() {
        let g = grid("simple");
        let err =
            |r: f64, p: f64, s: &[(f64, f64, f64)], m: &[f64]| coverage_curve(&g, r, p, s, m).unwrap_err().to_string();
        assert!(err(0.0, 1.0, &[], &[]).contains("radius_m"));
        assert!(err(0.2, 0.3, &[], &[]).contains("patch_m"));
        assert!(err(0.2, 1.0, &[], &[2.0, 1.0]).contains("increasing"));
        assert!(err(0.2, 1.0, &[], &[f64::NAN, 1.0]).contains("increasing"));
        assert!(err(0.2, 1.0, &[(0.0, f64::NAN, 1.0)], &[]).contains("index 0"));
        assert!(err(0.2, 1.0, &[(1.0, 1.5, 1.5), (0.5, 1.5, 1.5)], &[]).contains("time order"));
        // No samples: nothing visited at any mark.
        assert_eq!(coverage_curve(&g, 0.2, 1.0, &[], &[5.0]).unwrap()[0].visited, 0);
    }

    #[test]
    fn reports_mark_doubling_hours_and_the_end() {
        assert_eq!(doubling_hours(1800.0), [1800.0]);
        assert_eq!(doubling_hours(3600.0), [3600.0]);
        assert_eq!(doubling_hours(8.0 * 3600.0), [3600.0, 7200.0, 14400.0, 28800.0]);
        assert_eq!(doubling_hours(5.0 * 3600.0), [3600.0, 7200.0, 14400.0, 18000.0]);
        assert!(doubling_hours(0.0).is_empty());
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]
        /// Over any walk, coverage never falls, never exceeds the reachable patches, and the
        /// last mark counts every distinct reachable patch the walk was in.
        #[test]
        fn coverage_grows_and_counts_distinct_patches(
            seed in 0u64..8,
            steps in prop::collection::vec((0.0f64..15.0, 0.0f64..11.0), 1..200),
            patch in prop::sample::select(vec![1.0, 0.5, 0.25]),
        ) {
            let g = grid(&format!("random:rooms:{seed}"));
            let samples: Vec<_> = steps.iter().enumerate().map(|(k, &(x, y))| (k as f64, x, y)).collect();
            let marks: Vec<f64> = (0..=steps.len()).map(|k| k as f64).collect();
            let curve = coverage_curve(&g, 0.2, patch, &samples, &marks).unwrap();
            prop_assert_eq!(curve.len(), marks.len());
            prop_assert!(curve.windows(2).all(|w| w[0].visited <= w[1].visited));
            prop_assert!(curve.iter().all(|c| c.visited <= c.reachable));
            let mut distinct: Vec<(i64, i64)> = steps
                .iter()
                .filter(|&&(x, y)| {
                    let c = (((x / patch).floor() + 0.5) * patch, ((y / patch).floor() + 0.5) * patch);
                    let (r, col) = g.cell_of(c.0, c.1);
                    !g.layout().is_wall_i(r, col) && !g.disc_collides(c.0, c.1, 0.2)
                })
                .map(|&(x, y)| ((x / patch).floor() as i64, (y / patch).floor() as i64))
                .collect();
            distinct.sort_unstable();
            distinct.dedup();
            prop_assert_eq!(curve.last().unwrap().visited, distinct.len());
        }
    }
}
