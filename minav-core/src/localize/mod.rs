//! Reading the robot's pose out of a view by looking it up in the exploration: a view's
//! embedding is compared with every recorded frame's, and its pose is read off the recorded
//! poses of the nearest ones: by default through a local linear fit from their embeddings to
//! their poses ([`linear_pose`]), which places the view between its neighbours, or as their
//! mean ([`mean_pose`]). The result is an encoder ([`LocalizedEncoder`]) whose features are the
//! [`PoseFeatures`] of that estimate, so the policy, the goal similarity and the arrival test
//! all work on where the two views were taken rather than on how alike they look.
//!
//! Why: a goal-conditioned policy on image features has to learn, inside its networks, the map
//! from a view to where it was taken; the weight-free features hold that map only as a lookup
//! over many thousands of frames ([`readout`](crate::readout) measures how little of it
//! nearby pairs share), and a few hundred hidden units do not learn it. The lookup itself is
//! cheap and accurate on the simulator's recordings: with the default histograms, a frame of
//! the 8 h recording looked up among the others (its own 50 s of path left out) lands 0.156 m
//! rms from where it was taken by the mean of its 5 nearest, and the recipe trained on these
//! features reaches 82% of its goals (docs/results.md, "Looking the view up in the
//! exploration"); on the quickstart's 4 h recording the linear fit over 64 neighbours halves
//! the mean's 0.209 m to 0.100 m ("A linear fit over the neighbours").
//!
//! What it needs: the recorded poses of the exploration (odometry on a robot, which drifts;
//! views of one place taken far apart in time then carry different poses) and a map as large
//! as the recording (one embedding per frame, searched for every view: one pass over the map
//! per step, 2.6 ms for 144,000 frames of 64 values on a 2-core CPU). When a dataset is
//! localized for training, each frame is looked up among the frames more than
//! [`LocalizeConfig::exclude_records`] away from it in recorded order, so that its estimate is
//! as good as that of a new view, not read off its own neighbours in time.
//!
//! Distances are taken in `f32` as `|r|^2 - 2 r . q`: of unit-norm embeddings, two frames whose
//! distances differ by less than about `1e-7` may be ordered either way by the two ways of
//! computing them (and by builds that sum in another order), and the estimate then uses
//! the other, equally near frame. The same build gives the same bytes.

pub mod store;

use ndarray::{Array2, ArrayView2, Axis};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::encoder::Encoder;
use crate::error::{Error, Result};
use crate::pose_features::{PoseFeatureConfig, PoseFeatures};
use crate::processed::ProcessedDataset;
use crate::types::{Pose2, RgbImage};

/// How a view's pose is read off the poses of its nearest recorded frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseFit {
    /// Their mean pose ([`mean_pose`]): where the nearest frames were recorded, on average.
    Mean,
    /// A local linear fit from their embeddings to their poses, read at the view's embedding
    /// ([`linear_pose`]): how the pose changes with the embedding around the view, so the
    /// estimate lands between the neighbours where the view lies between them rather than at
    /// their centre. Halves the error of the mean on the simulator's recordings.
    Linear,
}

/// How views are looked up and what the features of the estimate are.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalizeConfig {
    /// Recorded frames per estimate: averaged ([`PoseFit::Mean`]) or fitted
    /// ([`PoseFit::Linear`]). Default 64, for the linear fit (the mean does best with 5: on the
    /// 8 h recording 0.161 m rms with 5, 0.170 m with 10, 0.188 m with 20).
    pub neighbours: usize,
    /// How the estimate is read off the neighbours. Default [`PoseFit::Linear`] (on the 4 h
    /// quickstart recording, each frame looked up among the others: 0.10 m rms against 0.21 m
    /// for the mean of 5; docs/results.md, "A linear fit over the neighbours").
    pub fit: PoseFit,
    /// The linear fit's ridge: added to the diagonal of its normal equations, except the
    /// intercept's, so that a fit over fewer neighbours than the embedding has values is still
    /// determined. Unused (and not checked) by the mean. Default 0.01 (for unit-norm embeddings).
    pub ridge: f64,
    /// When a dataset is localized for training, each frame is looked up among the frames more
    /// than this many records away from it (250: 50 s at 5 Hz). Default 250.
    pub exclude_records: usize,
    /// The features of the estimated pose. Default: [`PoseFeatureConfig`]'s (the pose critic's).
    pub features: PoseFeatureConfig,
}

impl Default for LocalizeConfig {
    fn default() -> Self {
        Self {
            neighbours: 64,
            fit: PoseFit::Linear,
            ridge: 0.01,
            exclude_records: 250,
            features: PoseFeatureConfig::default(),
        }
    }
}

impl LocalizeConfig {
    /// Checks every field.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        if self.neighbours == 0 {
            return Err(Error::config("neighbours", self.neighbours, "must be >= 1"));
        }
        if self.fit == PoseFit::Linear {
            check_ridge(self.ridge)?;
        }
        self.features.validate()
    }
}

/// Per row of `queries`, the indices of the `k` rows of `references` nearest to it in Euclidean
/// distance, nearest first (ties to the earlier reference), leaving out every reference `r`
/// with `skip(q, r)`. A query with fewer than `k` references left gets as many as there are.
///
/// One pass over the references per query, so a query's neighbours do not depend on the
/// others in its batch (an encoder's contract); several times faster for one query than a
/// matrix product that packs the whole map for it. [`nearest_indices_batched`] gives the
/// same for many queries at once (`cargo bench -p minav-core --bench localize` times both).
///
/// # Panics
///
/// If the queries' width differs from the references'.
pub fn nearest_indices(
    references: ArrayView2<'_, f32>,
    queries: ArrayView2<'_, f32>,
    k: usize,
    skip: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    nearest_with_norms(references, &row_norms(references), queries, k, skip)
}

/// [`nearest_indices`] with the references' squared norms given (a map computes them once).
fn nearest_with_norms(
    references: ArrayView2<'_, f32>,
    norms: &[f32],
    queries: ArrayView2<'_, f32>,
    k: usize,
    skip: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    assert_eq!(references.ncols(), queries.ncols(), "nearest_indices: queries as wide as the references");
    let flat = references.as_standard_layout();
    let flat = flat.as_slice().expect("a standard-layout array is contiguous");
    let d = references.ncols().max(1);
    let mut dots = Vec::with_capacity(references.nrows());
    queries
        .rows()
        .into_iter()
        .enumerate()
        .map(|(q, row)| {
            let row = row.to_vec();
            dots_into(flat, d, &row, &mut dots);
            nearest_of(q, dots.iter().copied(), norms, k, &skip)
        })
        .collect()
}

/// The [`dot`] of every `d`-wide row of `flat` with `query`, into `out`: the pass over the
/// map that every lookup makes, compiled for the widest SIMD the CPU offers (pulp's runtime
/// dispatch, once per pass). The same lanes are summed in the same order at any width, and no
/// multiply and add are fused, so every CPU gives the same bits.
fn dots_into(flat: &[f32], d: usize, query: &[f32], out: &mut Vec<f32>) {
    dots_of(flat, d, query, None, out);
}

/// As [`dots_into`], for the rows `rows` only (every row with `None`), in their order: the same
/// bits for each row as the whole pass gives it.
fn dots_of(flat: &[f32], d: usize, query: &[f32], rows: Option<&[usize]>, out: &mut Vec<f32>) {
    /// The pass as a `WithSimd` operation: `with_simd` is inlined into pulp's target-feature
    /// function, so the loop and [`dot`] are compiled for AVX2 where the CPU has it.
    struct Pass<'a> {
        flat: &'a [f32],
        d: usize,
        query: &'a [f32],
        rows: Option<&'a [usize]>,
        out: &'a mut Vec<f32>,
    }
    impl pulp::WithSimd for Pass<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            let d = self.d;
            self.out.clear();
            match self.rows {
                None => {
                    self.out.resize(self.flat.len() / d, 0.0);
                    for (i, o) in self.out.iter_mut().enumerate() {
                        *o = dot(&self.flat[i * d..(i + 1) * d], self.query);
                    }
                }
                Some(rows) => self.out.extend(rows.iter().map(|&i| dot(&self.flat[i * d..(i + 1) * d], self.query))),
            }
        }
    }
    pulp::Arch::new().dispatch(Pass { flat, d, query, rows, out });
}

/// [`nearest_indices`] through one matrix product per 256 queries: for many queries at once
/// (a dataset localized in itself), where the product's blocking keeps the map in cache. The
/// same neighbours up to rounding (the products' sums are taken in another order).
///
/// # Panics
///
/// If the queries' width differs from the references'.
pub fn nearest_indices_batched(
    references: ArrayView2<'_, f32>,
    queries: ArrayView2<'_, f32>,
    k: usize,
    skip: impl Fn(usize, usize) -> bool,
) -> Vec<Vec<usize>> {
    assert_eq!(references.ncols(), queries.ncols(), "nearest_indices: queries as wide as the references");
    let norms = row_norms(references);
    let mut out = Vec::with_capacity(queries.nrows());
    for (c, chunk) in queries.axis_chunks_iter(Axis(0), 256).enumerate() {
        let dots = chunk.dot(&references.t());
        for (j, row) in dots.rows().into_iter().enumerate() {
            out.push(nearest_of(c * 256 + j, row.iter().copied(), &norms, k, &skip));
        }
    }
    out
}

fn row_norms(references: ArrayView2<'_, f32>) -> Vec<f32> {
    references.rows().into_iter().map(|r| r.dot(&r)).collect()
}

/// The `k` nearest of one query, given its dot product with every reference. The query's own
/// norm is the same for every reference, so it is left out: reference `r` is at
/// `|r|^2 - 2 r . q` plus a constant.
fn nearest_of(
    q: usize,
    dots: impl Iterator<Item = f32>,
    norms: &[f32],
    k: usize,
    skip: &impl Fn(usize, usize) -> bool,
) -> Vec<usize> {
    nearest_among(q, dots.enumerate(), norms, k, skip)
}

/// [`nearest_of`] over some references only: `dots` gives `(reference, dot)` in increasing
/// reference order.
fn nearest_among(
    q: usize,
    dots: impl Iterator<Item = (usize, f32)>,
    norms: &[f32],
    k: usize,
    skip: &impl Fn(usize, usize) -> bool,
) -> Vec<usize> {
    // A max-heap of the k nearest so far, the farthest (and of equally far ones the latest) on
    // top: a nearer reference replaces it in log k steps, however many do.
    let mut best = std::collections::BinaryHeap::with_capacity(k + 1);
    for (r, p) in dots {
        let d = norms[r] - 2.0 * p;
        // Strictly nearer than the k-th so far: an equal distance keeps the earlier one.
        if (best.len() < k || best.peek().is_some_and(|b: &Near| d < b.0)) && !skip(q, r) {
            best.push(Near(d, r));
            if best.len() > k {
                best.pop();
            }
        }
    }
    best.into_sorted_vec().into_iter().map(|b| b.1).collect()
}

/// A reference's distance and index, ordered by distance and then index (the earlier first).
#[derive(Debug, Clone, Copy)]
struct Near(f32, usize);

impl PartialEq for Near {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}

impl Eq for Near {}

impl PartialOrd for Near {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Near {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.0.total_cmp(&other.0).then(self.1.cmp(&other.1))
    }
}

/// The dot product of two equally long slices, in eight lanes (which the compiler vectorises).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for i in 0..8 {
            lanes[i] += x[i] * y[i];
        }
    }
    lanes.iter().sum::<f32>() + tail
}

/// The mean of `poses` at `indices`: the mean position, and the heading of the mean unit
/// heading vector (the circular mean; 0 when the headings cancel).
///
/// # Panics
///
/// If `indices` is empty or one is out of range.
pub fn mean_pose(poses: &[Pose2], indices: &[usize]) -> Pose2 {
    assert!(!indices.is_empty(), "mean_pose needs at least one pose");
    let (mut x, mut y, mut c, mut s) = (0.0, 0.0, 0.0, 0.0);
    for &i in indices {
        let p = &poses[i];
        x += p.x;
        y += p.y;
        c += p.yaw.cos();
        s += p.yaw.sin();
    }
    let n = indices.len() as f64;
    Pose2 { x: x / n, y: y / n, yaw: s.atan2(c) }
}

fn check_ridge(ridge: f64) -> Result<()> {
    if ridge.is_finite() && ridge > 0.0 { Ok(()) } else { Err(Error::config("ridge", ridge, "must be finite and > 0")) }
}

/// The pose of `query` read off a linear fit over its nearest frames `indices` of `map`
/// (recorded at `poses`): the least-squares map, with ridge `ridge` on its slopes, from an
/// embedding's offset `e - query` to the pose's `x`, `y`, `cos yaw` and `sin yaw`, taken at
/// offset 0 (its intercept). The heading is the angle of the fitted `(cos, sin)`. Where the
/// pose is a smooth function of the embedding around the query, this interpolates between the
/// neighbours; their mean ([`mean_pose`]) only averages them, and is off by wherever the
/// query sits among them.
///
/// # Panics
///
/// If `indices` is empty or one is out of range, `query` is not as wide as `map`, or `ridge` is
/// not positive (without it a fit over fewer neighbours than unknowns is not determined).
pub fn linear_pose(map: ArrayView2<'_, f32>, poses: &[Pose2], indices: &[usize], query: &[f32], ridge: f64) -> Pose2 {
    assert!(!indices.is_empty(), "linear_pose needs at least one neighbour");
    assert_eq!(map.ncols(), query.len(), "linear_pose: the query as wide as the map");
    assert!(ridge > 0.0, "linear_pose: the ridge must be positive, not {ridge}");
    let n = query.len() + 1;
    // The normal equations (X^T X + R) c = X^T Y, with rows x = [1, e - query] and
    // y = [x, y, cos yaw, sin yaw]; R is the ridge on every slope.
    let mut a = vec![0.0f64; n * n];
    let mut b = vec![0.0f64; n * 4];
    let mut x = vec![0.0f64; n];
    x[0] = 1.0;
    for &i in indices {
        for (xi, (&e, &q)) in x[1..].iter_mut().zip(map.row(i).iter().zip(query)) {
            *xi = f64::from(e) - f64::from(q);
        }
        let p = &poses[i];
        let y = [p.x, p.y, p.yaw.cos(), p.yaw.sin()];
        for r in 0..n {
            let xr = x[r];
            for (acc, &xc) in a[r * n..r * n + r + 1].iter_mut().zip(&x[..=r]) {
                *acc += xr * xc;
            }
            for (acc, &yc) in b[r * 4..r * 4 + 4].iter_mut().zip(&y) {
                *acc += xr * yc;
            }
        }
    }
    for r in 1..n {
        a[r * n + r] += ridge;
    }
    match cholesky_solve(&mut a, &mut b, n, 4) {
        Some(()) => Pose2 { x: b[0], y: b[1], yaw: b[3].atan2(b[2]) },
        // With a positive ridge the equations are positive definite; only values beyond
        // `f64`'s range break the factorisation, and the mean is then the estimate.
        None => mean_pose(poses, indices),
    }
}

/// Solves `A X = B` in place for a symmetric positive definite `A` (`n x n`, its lower
/// triangle read, row-major) and `B` (`n x m`, row-major), by Cholesky factorisation; `B`
/// becomes `X`. `None` if `A` is not positive definite.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize, m: usize) -> Option<()> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        // Not positive, or NaN: not positive definite.
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
    }
    // L Y = B, then L^T X = Y.
    for c in 0..m {
        for i in 0..n {
            let mut v = b[i * m + c];
            for k in 0..i {
                v -= a[i * n + k] * b[k * m + c];
            }
            b[i * m + c] = v / a[i * n + i];
        }
        for i in (0..n).rev() {
            let mut v = b[i * m + c];
            for k in i + 1..n {
                v -= a[k * n + i] * b[k * m + c];
            }
            b[i * m + c] = v / a[i * n + i];
        }
    }
    Some(())
}

/// What [`Localizer::locate_next`] keeps from one lookup for the next: the last query looked up
/// over the whole map (the anchor), a lower bound on every frame's distance to it, and the last
/// neighbours found. It serves one map (another map's lookups start afresh); its lookups are
/// exact whatever it holds.
#[derive(Debug, Clone, Default)]
pub struct LookupMemory {
    /// The map's key, width and neighbour count the memory was made with.
    key: Option<(u64, usize, usize)>,
    anchor: Vec<f32>,
    far: Vec<f32>,
    last: Vec<usize>,
    dots: Vec<f32>,
    rows: Vec<usize>,
    full: u64,
    pruned: u64,
}

impl LookupMemory {
    /// How many lookups went over the whole map, and how many over the frames near the anchor.
    pub fn lookups(&self) -> (u64, u64) {
        (self.full, self.pruned)
    }

    fn serves(&self, key: u64, d: usize, k: usize) -> bool {
        self.key == Some((key, d, k)) && self.last.len() == k
    }
}

/// A 64-bit hash of a map's shape and bits (splitmix64 steps over the values).
fn map_key(map: &Array2<f32>) -> u64 {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut h = mix(map.nrows() as u64 ^ ((map.ncols() as u64) << 32));
    for v in map {
        h = mix(h ^ u64::from(v.to_bits()));
    }
    h
}

/// A map of recorded frames: one embedding and one pose each.
#[derive(Debug, Clone)]
pub struct Localizer {
    map: Array2<f32>,
    norms: Vec<f32>,
    /// A hash of the map's bits: a [`LookupMemory`] serves the map it was made on only.
    key: u64,
    /// The largest of `norms` (for [`locate_next`](Self::locate_next)'s rounding bound).
    max_norm: f32,
    poses: Vec<Pose2>,
    neighbours: usize,
    fit: PoseFit,
    ridge: f64,
}

impl Localizer {
    /// A map of `embeddings` (`[N, d]`) taken at `poses` (`[N, 3]`: `x, y, yaw`, a processed
    /// dataset's `poses.npy`), estimating the mean pose of `neighbours` frames
    /// ([`PoseFit::Mean`]; [`with_fit`](Self::with_fit) for another, [`of_config`](Self::of_config)
    /// for a [`LocalizeConfig`]'s).
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if the map is empty or the row counts differ or `poses` is not three wide;
    /// [`Error::NonFinite`] for a NaN or infinite value; [`Error::InvalidConfig`] for no neighbours.
    pub fn new(embeddings: Array2<f32>, poses: ArrayView2<'_, f32>, neighbours: usize) -> Result<Self> {
        if embeddings.nrows() == 0 || embeddings.ncols() == 0 {
            return Err(Error::shape("localizer map", "[N >= 1, d >= 1]", format!("{:?}", embeddings.dim())));
        }
        if poses.dim() != (embeddings.nrows(), 3) {
            return Err(Error::shape(
                "localizer poses",
                format!("[{}, 3] (x, y, yaw), one per map embedding", embeddings.nrows()),
                format!("{:?}", poses.dim()),
            ));
        }
        if neighbours == 0 {
            return Err(Error::config("neighbours", neighbours, "must be >= 1"));
        }
        if let Some(index) = embeddings.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "localizer map".into(), index });
        }
        if let Some(index) = poses.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "localizer poses".into(), index });
        }
        let poses = poses
            .rows()
            .into_iter()
            .map(|r| Pose2 { x: f64::from(r[0]), y: f64::from(r[1]), yaw: f64::from(r[2]) })
            .collect();
        let map = embeddings.as_standard_layout().into_owned();
        let (key, norms) = (map_key(&map), row_norms(map.view()));
        let max_norm = norms.iter().copied().fold(0.0f32, f32::max);
        Ok(Self { norms, map, key, max_norm, poses, neighbours, fit: PoseFit::Mean, ridge: 0.0 })
    }

    /// The map of [`new`](Self::new), estimating as `config` says (its `neighbours`, `fit`
    /// and `ridge`).
    ///
    /// # Errors
    ///
    /// As [`new`](Self::new) and [`with_fit`](Self::with_fit).
    pub fn of_config(embeddings: Array2<f32>, poses: ArrayView2<'_, f32>, config: &LocalizeConfig) -> Result<Self> {
        Self::new(embeddings, poses, config.neighbours)?.with_fit(config.fit, config.ridge)
    }

    /// The same map, reading its estimates off the neighbours with `fit` (`ridge` is the linear
    /// fit's, unused by the mean).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] for a linear fit whose ridge is not finite and positive.
    pub fn with_fit(mut self, fit: PoseFit, ridge: f64) -> Result<Self> {
        self.ridge = match fit {
            PoseFit::Mean => 0.0,
            PoseFit::Linear => {
                check_ridge(ridge)?;
                ridge
            }
        };
        self.fit = fit;
        Ok(self)
    }

    /// The estimate of `query` from its nearest frames `near`.
    fn estimate(&self, near: &[usize], query: &[f32]) -> Pose2 {
        match self.fit {
            PoseFit::Mean => mean_pose(&self.poses, near),
            PoseFit::Linear => linear_pose(self.map.view(), &self.poses, near, query, self.ridge),
        }
    }

    /// The map's frames.
    pub fn len(&self) -> usize {
        self.map.nrows()
    }

    /// True if the map has no frames (never, once built).
    pub fn is_empty(&self) -> bool {
        self.map.nrows() == 0
    }

    /// The width of the embeddings it looks up.
    pub fn dim(&self) -> usize {
        self.map.ncols()
    }

    /// The map's embeddings.
    pub fn map(&self) -> ArrayView2<'_, f32> {
        self.map.view()
    }

    /// The first 12 hex digits of the SHA-256 of the map's embeddings, its poses, the
    /// neighbour count and (for a linear fit: the mean's digests are those of the maps made
    /// before the fit existed) the fit and its ridge: two localizers with the same digest give
    /// the same estimates.
    pub fn digest(&self) -> String {
        let mut h = Sha256::new();
        h.update((self.map.nrows() as u64).to_le_bytes());
        h.update((self.map.ncols() as u64).to_le_bytes());
        h.update((self.neighbours as u64).to_le_bytes());
        if self.fit == PoseFit::Linear {
            h.update(b"linear");
            h.update(self.ridge.to_le_bytes());
        }
        for v in &self.map {
            h.update(v.to_le_bytes());
        }
        for p in &self.poses {
            for v in [p.x, p.y, p.yaw] {
                h.update(v.to_le_bytes());
            }
        }
        h.finalize().iter().take(6).map(|b| format!("{b:02x}")).collect()
    }

    /// The estimated pose of each row of `queries`.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if `queries` is not as wide as the map; [`Error::NonFinite`] for a NaN
    /// or infinite value.
    pub fn locate(&self, queries: ArrayView2<'_, f32>) -> Result<Vec<Pose2>> {
        self.check_queries(queries)?;
        let near = nearest_with_norms(self.map.view(), &self.norms, queries, self.neighbours, |_, _| false);
        Ok(near.iter().zip(queries.rows()).map(|(n, q)| self.estimate(n, &q.to_vec())).collect())
    }

    /// The estimated pose of one query, exactly as [`locate`](Self::locate) gives it, sped up
    /// for a stream of nearby queries (a robot's views, one per step) by what `memory` kept
    /// from the lookups before (start with `LookupMemory::default()`; one memory per stream).
    ///
    /// A lookup over the whole map leaves every frame's distance to its query (the anchor) in
    /// `memory`. The next query is `e` from the anchor and its previous neighbours lie within
    /// `t` of it, so by the triangle inequality only frames within `t + e` of the anchor can be
    /// among its neighbours: their distances are computed (with the same arithmetic, so the
    /// same bits) and every other frame is left out. When more than a quarter of the map is
    /// that close, the query is looked up over the whole map and becomes the anchor. The
    /// bounds allow a thousand times the rounding error of the distances, so the neighbours,
    /// and the estimate, are those of [`locate`](Self::locate) to the bit.
    ///
    /// # Errors
    ///
    /// As [`locate`](Self::locate).
    pub fn locate_next(&self, query: &[f32], memory: &mut LookupMemory) -> Result<Pose2> {
        self.check_queries(ArrayView2::from_shape((1, query.len()), query).expect("one row"))?;
        Ok(self.locate_checked_next(query, memory))
    }

    /// [`locate_next`](Self::locate_next) of a query [`check_queries`](Self::check_queries)
    /// passed.
    fn locate_checked_next(&self, query: &[f32], memory: &mut LookupMemory) -> Pose2 {
        let near = self.nearest_next(query, memory);
        self.estimate(&near, query)
    }

    /// [`Error::Shape`] unless `queries` is as wide as the map; [`Error::NonFinite`] for a NaN
    /// or infinite value (its index in `queries`, row-major).
    fn check_queries(&self, queries: ArrayView2<'_, f32>) -> Result<()> {
        if queries.ncols() != self.dim() {
            return Err(Error::shape(
                "localizer queries",
                format!("[B, {}]", self.dim()),
                format!("{:?}", queries.dim()),
            ));
        }
        if let Some(index) = queries.iter().position(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "localizer queries".into(), index });
        }
        Ok(())
    }

    /// [`locate_next`](Self::locate_next)'s neighbours.
    fn nearest_next(&self, query: &[f32], memory: &mut LookupMemory) -> Vec<usize> {
        let flat = self.map.as_slice().expect("the map is kept in standard layout");
        let (n, d, k) = (self.len(), self.dim(), self.neighbours.min(self.len()));
        let q2: f64 = query.iter().map(|&v| f64::from(v) * f64::from(v)).sum();
        // A bound on the rounding error of any frame's computed distance |r|^2 - 2 r.q: the
        // error of a d-term sum of products is below d u (|r|^2 + 2 |r| |q|), u = 2^-24; this
        // allows a thousand times that (and never less than 1e-30).
        let max_norm = f64::from(self.max_norm);
        let slack =
            1e-30 + 1000.0 * (d as f64 + 2.0) * f64::from(f32::EPSILON) * (max_norm + 2.0 * (max_norm * q2).sqrt());
        if memory.serves(self.key, d, k) {
            // The previous neighbours' distances bound the k-th nearest from above.
            dots_of(flat, d, query, Some(&memory.last), &mut memory.dots);
            let t = memory
                .last
                .iter()
                .zip(&memory.dots)
                .map(|(&r, &p)| f64::from(self.norms[r] - 2.0 * p))
                .fold(f64::MIN, f64::max);
            let e: f64 = memory.anchor.iter().zip(query).map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2)).sum();
            let radius = (e.sqrt() + (t + q2 + 2.0 * slack).max(0.0).sqrt()) * (1.0 + 1e-9);
            memory.rows.clear();
            memory.rows.extend((0..n).filter(|&r| f64::from(memory.far[r]) <= radius));
            if memory.rows.len() <= n / 4 {
                dots_of(flat, d, query, Some(&memory.rows), &mut memory.dots);
                let near = nearest_among(
                    0,
                    memory.rows.iter().copied().zip(memory.dots.iter().copied()),
                    &self.norms,
                    k,
                    &|_, _| false,
                );
                memory.pruned += 1;
                memory.last.clone_from(&near);
                return near;
            }
        }
        // Over the whole map: the query becomes the anchor, every frame's distance to it kept
        // as a lower bound (its computed square less the slack, rounded down).
        dots_into(flat, d, query, &mut memory.dots);
        let near = nearest_of(0, memory.dots.iter().copied(), &self.norms, k, &|_, _| false);
        memory.far.clear();
        memory.far.extend(memory.dots.iter().zip(&self.norms).map(|(&p, &nr)| {
            let lower = (f64::from(nr - 2.0 * p) + q2 - slack).max(0.0).sqrt() * (1.0 - 1e-9);
            (lower as f32).next_down().max(0.0)
        }));
        memory.anchor.clear();
        memory.anchor.extend_from_slice(query);
        memory.key = Some((self.key, d, k));
        memory.full += 1;
        memory.last.clone_from(&near);
        near
    }

    /// The estimated pose of each of the map's own frames, looked up among the frames more than
    /// `exclude_records` away from it in the map's order. The frames are shared among the
    /// cores in runs of 256 (the batches of [`nearest_indices_batched`], so the estimates are
    /// the same, to the byte, on any number of cores).
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] if the window leaves a frame no frame to be looked up among (a
    /// map of at most `2 exclude_records + 1` frames).
    pub fn locate_own(&self, exclude_records: usize) -> Result<Vec<Pose2>> {
        // The middle frame is the one with the fewest frames beyond the window: its farthest
        // frame is ceil((n - 1) / 2) records away.
        let n = self.len();
        if (n - 1).div_ceil(2) <= exclude_records {
            return Err(Error::config(
                "exclude_records",
                exclude_records,
                format!("leaves the middle frame of the {n}-frame map no frame to be looked up among"),
            ));
        }
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        Ok(self.locate_own_on(exclude_records, cores))
    }

    /// [`locate_own`](Self::locate_own) on `cores` threads (a window already checked).
    fn locate_own_on(&self, exclude_records: usize, cores: usize) -> Vec<Pose2> {
        let n = self.len();
        let per = n.div_ceil(cores.max(1)).div_ceil(256).max(1) * 256;
        let part = |from: usize| {
            let rows = self.map.slice(ndarray::s![from..(from + per).min(n), ..]);
            let near = nearest_indices_batched(self.map.view(), rows, self.neighbours, |q, r| {
                (from + q).abs_diff(r) <= exclude_records
            });
            near.iter().zip(rows.rows()).map(|(nb, q)| self.estimate(nb, &q.to_vec())).collect::<Vec<_>>()
        };
        let parts: Vec<Vec<Pose2>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (per..n).step_by(per).map(|from| scope.spawn(move || part(from))).collect();
            let mut parts = vec![part(0)];
            parts.extend(handles.into_iter().map(|h| h.join().expect("a localizing thread panicked")));
            parts
        });
        parts.concat()
    }
}

/// How far estimated poses lie from the recorded ones.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LocalizationReport {
    /// Poses compared.
    pub frames: usize,
    /// Root mean square of the position error, metres.
    pub rms_m: f64,
    /// Median position error, metres.
    pub median_m: f64,
    /// 90th percentile of the position error, metres.
    pub p90_m: f64,
    /// Median absolute heading error, degrees.
    pub heading_median_deg: f64,
}

impl LocalizationReport {
    /// Compares `estimates` with `truth`, pose by pose.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if the two differ in length or are empty.
    pub fn of(estimates: &[Pose2], truth: &[Pose2]) -> Result<Self> {
        if estimates.len() != truth.len() || estimates.is_empty() {
            return Err(Error::shape(
                "localization report",
                format!("{} estimates, one per recorded pose (at least one)", truth.len()),
                format!("{}", estimates.len()),
            ));
        }
        let mut d: Vec<f64> = estimates.iter().zip(truth).map(|(e, t)| (e.x - t.x).hypot(e.y - t.y)).collect();
        let mut h: Vec<f64> = estimates
            .iter()
            .zip(truth)
            .map(|(e, t)| (e.yaw - t.yaw).sin().atan2((e.yaw - t.yaw).cos()).abs().to_degrees())
            .collect();
        let rms_m = (d.iter().map(|v| v * v).sum::<f64>() / d.len() as f64).sqrt();
        d.sort_by(f64::total_cmp);
        h.sort_by(f64::total_cmp);
        let at = |v: &[f64], q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Ok(Self { frames: d.len(), rms_m, median_m: at(&d, 0.5), p90_m: at(&d, 0.9), heading_median_deg: at(&h, 0.5) })
    }

    /// One line: "0.170 m rms (median 0.112, 90% within 0.269 m), heading 2.1 degrees median".
    pub fn summary(&self) -> String {
        format!(
            "{:.3} m rms (median {:.3}, 90% within {:.3} m), heading {:.1} degrees median",
            self.rms_m, self.median_m, self.p90_m, self.heading_median_deg
        )
    }
}

/// The identity of a [`LocalizedEncoder`] over `inner_identity`: `localized-<digest>-<inner>`,
/// the digest covering the map ([`Localizer::digest`]) and the pose features' settings.
pub fn localized_identity(localizer: &Localizer, features: &PoseFeatureConfig, inner_identity: &str) -> String {
    let mut h = Sha256::new();
    h.update(localizer.digest());
    h.update(serde_json::to_vec(features).unwrap_or_default());
    let digest: String = h.finalize().iter().take(6).map(|b| format!("{b:02x}")).collect();
    format!("localized-{digest}-{inner_identity}")
}

/// An encoder whose features are the [`PoseFeatures`] of the pose a [`Localizer`] reads out of
/// the inner encoder's embedding. Its similarity (the cosine of two such vectors) is about
/// `(exp(-sigma^2 d^2 / 2) + w cos(dyaw)) / (1 + w)` for estimates `d` apart.
#[derive(Debug, Clone)]
pub struct LocalizedEncoder<E> {
    inner: E,
    localizer: Localizer,
    features: PoseFeatures,
    identity: String,
    /// The lookups' memory: the views an encoder sees come one step apart
    /// ([`Localizer::locate_next`]; the estimates are [`Localizer::locate`]'s).
    memory: LookupMemory,
}

impl<E: Encoder> LocalizedEncoder<E> {
    /// `inner` looked up in `localizer`, whose map holds `inner`'s embeddings.
    ///
    /// # Errors
    ///
    /// [`Error::Shape`] if the map is not as wide as `inner`'s embeddings; the feature config's
    /// errors.
    pub fn new(inner: E, localizer: Localizer, features: &PoseFeatureConfig) -> Result<Self> {
        if localizer.dim() != inner.dim() {
            return Err(Error::shape(
                "localizer map",
                format!("[N, {}] (the inner encoder's width)", inner.dim()),
                format!("[{}, {}]", localizer.len(), localizer.dim()),
            ));
        }
        let identity = localized_identity(&localizer, features, &inner.identity());
        Ok(Self { features: PoseFeatures::new(features)?, inner, localizer, identity, memory: LookupMemory::default() })
    }

    /// The map it looks views up in.
    pub fn localizer(&self) -> &Localizer {
        &self.localizer
    }

    /// The estimated pose of each image.
    ///
    /// # Errors
    ///
    /// The inner encoder's errors and [`Localizer::locate`]'s.
    pub fn locate(&mut self, images: &[RgbImage]) -> Result<Vec<Pose2>> {
        let inner = self.inner.encode(images)?;
        self.localizer.check_queries(inner.view())?;
        let rows = inner.as_standard_layout();
        let rows = rows.as_slice().expect("a standard-layout array is contiguous");
        Ok(rows
            .chunks_exact(self.localizer.dim())
            .map(|q| self.localizer.locate_checked_next(q, &mut self.memory))
            .collect())
    }
}

impl<E: Encoder> Encoder for LocalizedEncoder<E> {
    fn dim(&self) -> usize {
        self.features.dim()
    }

    fn identity(&self) -> String {
        self.identity.clone()
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        let poses = self.locate(images)?;
        Ok(self.features.of_each(&poses))
    }

    fn preferred_batch_size(&self) -> usize {
        self.inner.preferred_batch_size()
    }

    fn spec(&self) -> Option<serde_json::Value> {
        self.inner.spec()
    }
}

/// A processed dataset localized in itself: its embeddings become the map (returned), and each
/// frame's embedding the pose features of its estimate among the frames more than
/// `config.exclude_records` away ([`Localizer::locate_own`]). The encoder identity becomes
/// [`localized_identity`] of the dataset's, the dimension the features'; everything else is
/// kept. Returns the dataset and the localizer, with how far the estimates lie from the
/// recorded poses.
///
/// # Errors
///
/// [`Error::Shape`] naming `poses.npy` when the dataset has no poses; the config's and
/// [`Localizer`]'s errors.
pub fn localize_dataset(
    ds: &ProcessedDataset,
    config: &LocalizeConfig,
) -> Result<(ProcessedDataset, Localizer, LocalizationReport)> {
    config.validate()?;
    let poses = ds.poses.as_ref().ok_or_else(|| Error::shape("localizing poses.npy", "recorded poses", "none"))?;
    let localizer = Localizer::of_config(ds.embeddings.clone(), poses.view(), config)?;
    let estimates = localizer.locate_own(config.exclude_records)?;
    let features = PoseFeatures::new(&config.features)?;
    let mut out = ds.clone();
    out.embeddings = features.of_each(&estimates);
    out.meta.encoder = localized_identity(&localizer, &config.features, &ds.meta.encoder);
    out.meta.dim = features.dim();
    let report = LocalizationReport::of(&estimates, &localizer.poses)?;
    Ok((out, localizer, report))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use proptest::prelude::*;

    /// Brute force: every reference's distance, sorted by (distance, index).
    fn brute(
        refs: ArrayView2<'_, f32>,
        q: ArrayView2<'_, f32>,
        k: usize,
        skip: impl Fn(usize, usize) -> bool,
    ) -> Vec<Vec<usize>> {
        q.rows()
            .into_iter()
            .enumerate()
            .map(|(qi, row)| {
                let mut d: Vec<(f32, usize)> = refs
                    .rows()
                    .into_iter()
                    .enumerate()
                    .filter(|&(r, _)| !skip(qi, r))
                    .map(|(r, rr)| ((&rr - &row).mapv(|v| v * v).sum(), r))
                    .collect();
                d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                d.into_iter().take(k).map(|x| x.1).collect()
            })
            .collect()
    }

    #[test]
    fn the_nearest_come_first_and_ties_go_to_the_earlier() {
        let refs = array![[0.0f32, 0.0], [1.0, 0.0], [1.0, 0.0], [3.0, 0.0]];
        let q = array![[0.9f32, 0.0], [2.9, 0.0]];
        assert_eq!(nearest_indices(refs.view(), q.view(), 2, |_, _| false), vec![vec![1, 2], vec![3, 1]]);
        // Leaving out reference 1 for the first query only.
        assert_eq!(nearest_indices(refs.view(), q.view(), 2, |q, r| q == 0 && r == 1), vec![vec![2, 0], vec![3, 1]]);
        // More neighbours asked for than there are: all of them.
        assert_eq!(nearest_indices(refs.view(), q.view(), 9, |_, r| r > 1)[0], vec![1, 0]);
    }

    #[test]
    fn a_map_localized_in_itself_is_the_same_on_any_number_of_cores() {
        // 700 frames: three runs of 256 on three cores, two on two.
        let emb = Array2::from_shape_fn((700, 3), |(i, c)| ((i * (c + 3)) as f32 * 0.37).sin());
        let poses = Array2::from_shape_fn((700, 3), |(i, c)| ((i * (c + 1)) as f32 * 0.11).cos());
        for fit in [PoseFit::Mean, PoseFit::Linear] {
            let loc = Localizer::new(emb.clone(), poses.view(), 6).unwrap().with_fit(fit, 0.01).unwrap();
            let one = loc.locate_own_on(20, 1);
            // Each frame on its own: its nearest beyond the window, read off as the fit says.
            for q in [0, 255, 256, 300, 511, 512, 699] {
                let row = emb.row(q).to_owned().insert_axis(Axis(0));
                let near = nearest_indices(emb.view(), row.view(), 6, |_, r| q.abs_diff(r) <= 20).remove(0);
                let want = loc.estimate(&near, emb.row(q).as_slice().unwrap());
                assert!(one[q].distance(&want) < 1e-9 && (one[q].yaw - want.yaw).abs() < 1e-9, "{fit:?} frame {q}");
            }
            for cores in [2, 3, 16] {
                assert_eq!(loc.locate_own_on(20, cores), one, "{fit:?} on {cores} cores");
            }
        }
    }

    #[test]
    fn the_mean_heading_is_circular() {
        let poses = [Pose2 { x: 0.0, y: 0.0, yaw: 3.1 }, Pose2 { x: 2.0, y: 4.0, yaw: -3.1 }];
        let m = mean_pose(&poses, &[0, 1]);
        assert!((m.x - 1.0).abs() < 1e-12 && (m.y - 2.0).abs() < 1e-12);
        // The mean of headings either side of pi is pi, not 0.
        assert!((m.yaw.abs() - std::f64::consts::PI).abs() < 1e-9, "{}", m.yaw);
    }

    /// A map along a line: embeddings a smooth function of the position, poses on the line.
    fn line(n: usize) -> (Array2<f32>, Array2<f32>) {
        let emb = Array2::from_shape_fn((n, 2), |(i, c)| {
            let t = i as f32 * 0.05;
            if c == 0 { t.cos() } else { t.sin() }
        });
        let poses = Array2::from_shape_fn((n, 3), |(i, c)| if c == 0 { i as f32 * 0.01 } else { 0.0 });
        (emb, poses)
    }

    #[test]
    fn a_view_is_placed_where_its_neighbours_were_recorded() {
        let (emb, poses) = line(100);
        let loc = Localizer::new(emb.clone(), poses.view(), 3).unwrap();
        // A view halfway between frames 40 and 41 lands between them.
        let mid = ((&emb.row(40) + &emb.row(41)) / 2.0).insert_axis(Axis(0));
        let p = loc.locate(mid.view()).unwrap()[0];
        assert!((p.x - 0.405).abs() < 0.006, "{p:?}");
        // A frame looked up in its own map, its neighbours in time left out: the nearest frames
        // beyond the window, on both sides.
        let own = loc.locate_own(2).unwrap();
        assert!((own[50].x - 0.5).abs() < 0.04, "{:?}", own[50]);
        // At the end of the line only frames on one side remain: placed 3 to 5 frames back.
        assert!((own[99].x - 0.95).abs() < 0.011, "{:?}", own[99]);
        // With a window of 50 the middle frame (49 or 50) would have none left.
        assert!(loc.locate_own(50).unwrap_err().to_string().contains("exclude_records"));
        assert!(loc.locate_own(49).is_ok());
    }

    #[test]
    fn bad_maps_and_queries_are_refused() {
        let (emb, poses) = line(10);
        let e = |r: Result<Localizer>| r.unwrap_err().to_string();
        assert!(e(Localizer::new(emb.clone(), poses.slice(ndarray::s![..9, ..]), 2)).contains("localizer poses"));
        assert!(e(Localizer::new(emb.clone(), poses.view(), 0)).contains("neighbours"));
        assert!(e(Localizer::new(Array2::zeros((0, 2)), Array2::zeros((0, 3)).view(), 2)).contains("localizer map"));
        let mut nan = emb.clone();
        nan[[3, 1]] = f32::NAN;
        assert!(e(Localizer::new(nan, poses.view(), 2)).contains("localizer map"));
        let loc = Localizer::new(emb, poses.view(), 2).unwrap();
        assert!(loc.locate(Array2::zeros((1, 3)).view()).unwrap_err().to_string().contains("[B, 2]"));
        assert!(loc.locate(array![[f32::INFINITY, 0.0]].view()).is_err());
        assert!(LocalizeConfig { neighbours: 0, ..Default::default() }.validate().is_err());
    }

    #[test]
    fn the_digest_changes_with_the_map() {
        let (emb, poses) = line(10);
        let a = Localizer::new(emb.clone(), poses.view(), 2).unwrap();
        assert_eq!(a.digest(), Localizer::new(emb.clone(), poses.view(), 2).unwrap().digest());
        assert_ne!(a.digest(), Localizer::new(emb.clone(), poses.view(), 3).unwrap().digest());
        let mut moved = poses.clone();
        moved[[4, 0]] += 0.5;
        assert_ne!(a.digest(), Localizer::new(emb, moved.view(), 2).unwrap().digest());
        assert_eq!(a.digest().len(), 12);
    }

    #[test]
    fn the_report_measures_position_and_heading_errors() {
        let truth: Vec<Pose2> = (0..5).map(|i| Pose2 { x: f64::from(i), y: 0.0, yaw: 3.0 }).collect();
        let est: Vec<Pose2> =
            truth.iter().enumerate().map(|(i, p)| Pose2 { y: 0.1 * i as f64, yaw: -3.0, ..*p }).collect();
        let r = LocalizationReport::of(&est, &truth).unwrap();
        assert_eq!(r.frames, 5);
        assert!((r.rms_m - (0.3f64 / 5.0).sqrt()).abs() < 1e-9, "{r:?}");
        assert!((r.median_m - 0.2).abs() < 1e-12 && (r.p90_m - 0.4).abs() < 1e-12, "{r:?}");
        // 3 and -3 rad are 2 pi - 6 rad apart, not 6.
        assert!((r.heading_median_deg - (2.0 * std::f64::consts::PI - 6.0).to_degrees()).abs() < 1e-9, "{r:?}");
        assert!(r.summary().contains("m rms (median 0.200"), "{}", r.summary());
        assert!(LocalizationReport::of(&est[..4], &truth).is_err());
        assert!(LocalizationReport::of(&[], &[]).is_err());
    }

    use crate::testing::MeanColourEncoder as MeanColour;

    #[test]
    fn the_localized_encoder_keeps_the_encoder_contract_and_names_its_map() {
        // A map of 40 grey levels recorded along a line: grey g at x = g / 100 m.
        let greys: Vec<u8> = (0..40).map(|i| 40 + 4 * i).collect();
        let images: Vec<RgbImage> = greys.iter().map(|&g| RgbImage::filled(4, 4, [g, g, g]).unwrap()).collect();
        let map = MeanColour.encode(&images).unwrap();
        let poses = Array2::from_shape_fn((40, 3), |(i, c)| if c == 0 { f32::from(greys[i]) / 100.0 } else { 0.0 });
        let features = PoseFeatureConfig::default();
        let mut enc =
            LocalizedEncoder::new(MeanColour, Localizer::new(map, poses.view(), 2).unwrap(), &features).unwrap();
        assert_eq!(enc.dim(), PoseFeatures::new(&features).unwrap().dim());
        assert!(
            enc.identity().starts_with("localized-") && enc.identity().ends_with("-mean-colour"),
            "{}",
            enc.identity()
        );
        let views: Vec<RgbImage> =
            [41u8, 90, 150, 199].iter().map(|&g| RgbImage::filled(4, 4, [g, g, g]).unwrap()).collect();
        crate::testing::check_encoder(&mut enc, &views).unwrap();
        // Grey 90 lies between the recorded 88 and 92: placed between them.
        let p = enc.locate(&views[1..2]).unwrap()[0];
        assert!((p.x - 0.90).abs() < 1e-6 && p.yaw == 0.0, "{p:?}");
        // Other pose features: another identity. A map of another width: refused.
        let (map, poses) = line(40);
        let other = PoseFeatureConfig { sigma_rad_per_m: 3.0, ..features };
        let a = LocalizedEncoder::new(
            MeanColour,
            Localizer::new(enc.localizer().map().to_owned(), poses.view(), 2).unwrap(),
            &other,
        );
        assert_ne!(a.unwrap().identity(), enc.identity());
        let e =
            LocalizedEncoder::new(MeanColour, Localizer::new(map, poses.view(), 2).unwrap(), &features).unwrap_err();
        assert!(e.to_string().contains("inner encoder's width"), "{e}");
    }

    /// Along a smooth path through a large map most lookups leave most of the map out, and
    /// each gives `locate`'s estimate; a query of the wrong width or with a NaN is refused.
    #[test]
    fn locate_next_leaves_most_of_the_map_out_along_a_path() {
        // A map along a curve in 8 dimensions, 4,000 frames, and 200 queries along it between
        // its frames.
        let point = |t: f32| -> Vec<f32> { (0..8).map(|j| (t * (1.0 + j as f32 * 0.37)).sin() * 3.0).collect() };
        let emb = Array2::from_shape_fn((4000, 8), |(i, j)| point(i as f32 * 0.005)[j]);
        let poses = Array2::from_shape_fn((4000, 3), |(i, j)| if j == 0 { i as f32 * 0.01 } else { 0.0 });
        let loc = Localizer::new(emb, poses.view(), 16).unwrap().with_fit(PoseFit::Linear, 0.01).unwrap();
        let mut memory = LookupMemory::default();
        for s in 0..200 {
            let q = point(5.0 + s as f32 * 0.0123);
            let want = loc.locate(ndarray::aview2(&[[q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7]]])).unwrap()[0];
            assert_eq!(loc.locate_next(&q, &mut memory).unwrap(), want, "step {s}");
        }
        let (full, pruned) = memory.lookups();
        assert!(pruned >= 150 && full + pruned == 200, "{full} over the whole map, {pruned} over part of it");
        assert!(loc.locate_next(&[0.0; 7], &mut memory).unwrap_err().to_string().contains('8'));
        let mut nan = vec![0.0f32; 8];
        nan[3] = f32::NAN;
        assert!(matches!(loc.locate_next(&nan, &mut memory), Err(Error::NonFinite { index: 3, .. })));
    }

    proptest! {
        #[test]
        fn nearest_indices_matches_brute_force(
            refs in proptest::collection::vec(-3i8..3, 2 * 40),
            qs in proptest::collection::vec(-3i8..3, 2 * 7),
            k in 1usize..8,
            window in 0usize..5,
        ) {
            // Small integers: many exact ties, which must go to the earlier reference.
            let refs = Array2::from_shape_vec((40, 2), refs.into_iter().map(f32::from).collect()).unwrap();
            let qs = Array2::from_shape_vec((7, 2), qs.into_iter().map(f32::from).collect()).unwrap();
            let skip = |q: usize, r: usize| q.abs_diff(r) <= window;
            let want = brute(refs.view(), qs.view(), k, skip);
            prop_assert_eq!(nearest_indices(refs.view(), qs.view(), k, skip), want.clone());
            prop_assert_eq!(nearest_indices_batched(refs.view(), qs.view(), k, skip), want);
        }

        /// A stream of queries (a random walk through the map's space with jumps, small
        /// integer maps full of exact ties, fits mean and linear) gets from `locate_next` the
        /// neighbours and the estimates of `locate`, to the bit, whichever map the memory last
        /// served.
        #[test]
        fn locate_next_is_locate(
            map in proptest::collection::vec(-3i8..3, 60 * 3),
            other in proptest::collection::vec(-3i8..3, 60 * 3),
            steps in proptest::collection::vec((proptest::collection::vec(-0.3f32..0.3, 3), proptest::bool::weighted(0.1)), 1..40),
            k in 1usize..9,
            linear: bool,
        ) {
            let build = |m: Vec<i8>| {
                let emb = Array2::from_shape_vec((60, 3), m.into_iter().map(f32::from).collect()).unwrap();
                let poses = Array2::from_shape_fn((60, 3), |(i, j)| (i * (j + 1)) as f32 * 0.1);
                let fit = if linear { PoseFit::Linear } else { PoseFit::Mean };
                Localizer::new(emb, poses.view(), k).unwrap().with_fit(fit, 0.01).unwrap()
            };
            let (loc, other) = (build(map), build(other));
            let mut memory = LookupMemory::default();
            let mut q = vec![0.0f32; 3];
            for (i, (step, jump)) in steps.iter().enumerate() {
                for (v, s) in q.iter_mut().zip(step) {
                    *v = if *jump { 10.0 * s } else { *v + s };
                }
                // Every seventh query goes to the other map through the same memory.
                let l = if i % 7 == 6 { &other } else { &loc };
                let want = l.locate(ndarray::aview2(&[[q[0], q[1], q[2]]])).unwrap()[0];
                let got = l.locate_next(&q, &mut memory).unwrap();
                prop_assert_eq!((got.x.to_bits(), got.y.to_bits(), got.yaw.to_bits()), (want.x.to_bits(), want.y.to_bits(), want.yaw.to_bits()));
                let full = nearest_with_norms(l.map(), &l.norms, ndarray::aview2(&[[q[0], q[1], q[2]]]), k, |_, _| false);
                prop_assert_eq!(&memory.last, &full[0]);
            }
        }

        /// Neighbours all recorded at one pose give that pose, whatever their embeddings and
        /// the query's: the intercept alone fits them exactly, at no cost in ridge.
        #[test]
        fn neighbours_at_one_pose_give_that_pose(
            emb in proptest::collection::vec(-1.0f32..1.0, 6 * 4),
            query in proptest::collection::vec(-1.0f32..1.0, 4),
            (x, y, yaw) in (-5.0f64..5.0, -5.0f64..5.0, -3.1f64..3.1),
            k in 1usize..7,
            ridge in 1e-4f64..1.0,
        ) {
            let map = Array2::from_shape_vec((6, 4), emb).unwrap();
            let poses = vec![Pose2 { x, y, yaw }; 6];
            let idx: Vec<usize> = (0..k).collect();
            let p = linear_pose(map.view(), &poses, &idx, &query, ridge);
            prop_assert!((p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9 && (p.yaw - yaw).abs() < 1e-9, "{:?}", p);
        }

        /// The fit does not depend on the order its neighbours come in.
        #[test]
        fn the_linear_fit_ignores_the_neighbours_order(
            emb in proptest::collection::vec(-1.0f32..1.0, 8 * 3),
            pos in proptest::collection::vec(-2.0f64..2.0, 8 * 3),
            query in proptest::collection::vec(-1.0f32..1.0, 3),
            seed in any::<u64>(),
        ) {
            let map = Array2::from_shape_vec((8, 3), emb).unwrap();
            let poses: Vec<Pose2> = pos.chunks(3).map(|c| Pose2::new(c[0], c[1], c[2])).collect();
            let idx: Vec<usize> = (0..8).collect();
            let mut shuffled = idx.clone();
            let mut rng = <rand::rngs::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
            rand::seq::SliceRandom::shuffle(&mut shuffled[..], &mut rng);
            let (a, b) = (linear_pose(map.view(), &poses, &idx, &query, 0.01), linear_pose(map.view(), &poses, &shuffled, &query, 0.01));
            prop_assert!(a.distance(&b) < 1e-9 && (a.yaw - b.yaw).abs() < 1e-9, "{:?} {:?}", a, b);
        }
    }

    /// Poses that are an affine function of the embedding: the linear fit reads the pose of a
    /// query off its neighbours wherever it lies among them, the mean only at their centre.
    #[test]
    fn the_linear_fit_interpolates_where_the_mean_averages() {
        // 3-D embeddings on a grid; x = 2 e0 - e1 + 0.5, y = e2, yaw = 0.3 e0.
        let mut rows = Vec::new();
        for i in 0..5 {
            for j in 0..5 {
                for k in 0..5 {
                    rows.extend([i as f32 * 0.1, j as f32 * 0.1, k as f32 * 0.1]);
                }
            }
        }
        let map = Array2::from_shape_vec((125, 3), rows).unwrap();
        let pose_of = |e: &[f32]| {
            let e: Vec<f64> = e.iter().map(|&v| f64::from(v)).collect();
            Pose2::new(2.0 * e[0] - e[1] + 0.5, e[2], 0.3 * e[0])
        };
        let poses: Vec<Pose2> = map.rows().into_iter().map(|r| pose_of(r.as_slice().unwrap())).collect();
        // A query off the grid's points, and its 20 nearest frames: not centred on it.
        let query = [0.07f32, 0.33, 0.11];
        let near = nearest_indices(map.view(), ndarray::aview2(&[query]), 20, |_, _| false).remove(0);
        let want = pose_of(&query);
        let lin = linear_pose(map.view(), &poses, &near, &query, 1e-6);
        assert!(lin.distance(&want) < 1e-4 && (lin.yaw - want.yaw).abs() < 1e-4, "{lin:?} against {want:?}");
        let mean = mean_pose(&poses, &near);
        assert!(mean.distance(&want) > 0.01, "{mean:?} against {want:?}");
        // Fewer neighbours than the fit has unknowns: the ridge keeps it determined and near.
        let few = linear_pose(map.view(), &poses, &near[..2], &query, 0.01);
        assert!(few.x.is_finite() && few.distance(&want) < 0.3, "{few:?}");
        // Through a Localizer: its estimate is the fit's; the config's ridge is checked.
        let flat = Array2::from_shape_fn((125, 3), |(i, c)| match c {
            0 => poses[i].x as f32,
            1 => poses[i].y as f32,
            _ => poses[i].yaw as f32,
        });
        let loc = Localizer::new(map.clone(), flat.view(), 20).unwrap().with_fit(PoseFit::Linear, 1e-6).unwrap();
        let p = loc.locate(ndarray::aview2(&[query])).unwrap()[0];
        assert!(p.distance(&want) < 1e-3, "{p:?}");
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let err = Localizer::new(map.clone(), flat.view(), 20).unwrap().with_fit(PoseFit::Linear, bad).unwrap_err();
            assert!(err.to_string().contains("ridge"), "{err}");
            assert!(LocalizeConfig { ridge: bad, ..Default::default() }.validate().is_err());
            // The mean does not use it.
            assert!(LocalizeConfig { ridge: bad, fit: PoseFit::Mean, ..Default::default() }.validate().is_ok());
        }
        // The mean ignores the ridge; the digest tells the fits apart, and a mean's is the one
        // it had before the fit existed (so datasets localized then keep their identity).
        let mean_loc = Localizer::new(map.clone(), flat.view(), 20).unwrap();
        assert_eq!(mean_loc.digest(), mean_loc.clone().with_fit(PoseFit::Mean, f64::NAN).unwrap().digest());
        assert_ne!(mean_loc.digest(), loc.digest());
        let config = LocalizeConfig { neighbours: 20, ridge: 1e-6, ..Default::default() };
        assert_eq!(Localizer::of_config(map, flat.view(), &config).unwrap().digest(), loc.digest());
    }
}
