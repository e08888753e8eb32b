//! [`HistogramEncoder`]: a weight-free place descriptor: colour histograms of vertical strips.
//!
//! Downsampled pixels ([`crate::PixelEncoder`]) change as soon as the robot moves a few
//! centimetres, because every texture edge moves to another cell; at the same time many views
//! from different places share the same coarse layout of floor, wall and ceiling. Both hurt the
//! arrival test, which compares a view with the goal's. A histogram of the colours seen in each
//! vertical strip of the image keeps what identifies a place (which coloured walls are in view,
//! and roughly where) and drops where exactly each edge falls. Measured on the simulator's
//! quickstart recording with [`minav_core::aliasing::alias_probe`], see `docs/results.md`.

use minav_core::{Encoder, Error, Result, RgbImage};
use ndarray::Array2;
use serde::{Deserialize, Serialize};

/// Configuration of [`HistogramEncoder`]; the embedding has `strips x bands x hue_bins x
/// value_bins` entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HistogramEncoderConfig {
    /// Vertical strips across the image, each with its own histogram. Default 4. More strips
    /// place each colour's bearing more finely: with 16, views 0.5 to 1 m short of a goal and
    /// facing the same way match it about a quarter as often, which lifts what arrival on these
    /// features allows a perfect planner from 72% to 80% in the simulator (docs/results.md,
    /// "More strips"); policies learned on them measured no better, so the default stays.
    pub strips: u32,
    /// Bands by distance from the image's middle row (inner rows to outer rows), each with its
    /// own histogram per strip. With a level camera at half the walls' height the middle row
    /// is the horizon, and a wall's colour reaches the outer bands only when the wall is near,
    /// so bands tell how far the walls in view are. Default 1 (no bands).
    pub bands: u32,
    /// Hue bins around the colour circle. Default 16.
    pub hue_bins: u32,
    /// Brightness (HSV value) bins. Default 3.
    pub value_bins: u32,
    /// Column bins of the floor line appended to the histograms (0: none, the default): per bin,
    /// how far below the middle row the floor begins, which on a flat floor with a level camera
    /// is the nearness of the wall in that direction (see [`floor_line`]). The histograms say
    /// which walls are in view; the floor line says how far away each one is.
    pub floor_line: u32,
}

impl Default for HistogramEncoderConfig {
    fn default() -> Self {
        Self { strips: 4, bands: 1, hue_bins: 16, value_bins: 3, floor_line: 0 }
    }
}

/// The colour step (the sum of the red, green and blue differences, out of 765) between two
/// vertically adjacent pixels that [`floor_line`] takes for the edge between a wall and the floor.
/// The simulator's floor shades by about 5 per row of a 64-pixel-high image.
pub const FLOOR_EDGE: u32 = 24;

/// Per column bin (`bins` of equal width across the image), the mean over its columns of the
/// floor line's nearness: scanning each column up from the bottom row, the first pair of
/// vertically adjacent pixels that differ by more than [`FLOOR_EDGE`] is where the floor ends;
/// the nearness is the floor's top row's distance below the middle row, as a share of the lower
/// half (0 at the middle row). A column with no such step below the middle row is all one
/// surface there: a wall that fills it (nearness 1), unless the step comes at the middle row
/// itself (the floor meeting the ceiling at the horizon, nothing in view: 0).
///
/// With a level camera at height `c` above a flat floor and focal length `f` pixels, a wall at
/// distance `d` meets the floor `f c / d` rows below the middle row, so the nearness is `2 f c /
/// (d h)`, inversely proportional to the distance, until the wall fills the column (`d <= 2 f c
/// / h`). Textures whose colour matches the floor's at their foot make a column read too far.
///
/// No bins give an empty line; a bin with no columns (more bins than columns) reads 0.
pub fn floor_line(image: &RgbImage, bins: usize) -> Vec<f64> {
    if bins == 0 {
        return Vec::new();
    }
    let (w, h) = (image.width() as usize, image.height() as usize);
    let px = image.as_bytes();
    let mut sums = vec![0.0f64; bins];
    let mut counts = vec![0usize; bins];
    let half = h / 2;
    let step = |x: usize, y: usize| -> u32 {
        let (a, b) = ((y * w + x) * 3, ((y - 1) * w + x) * 3);
        (0..3).map(|k| u32::from(px[a + k].abs_diff(px[b + k]))).sum()
    };
    for x in 0..w {
        // The floor's top row: the lowest row whose step to the row above is an edge.
        let top = (half.max(1)..h).rev().find(|&y| step(x, y) > FLOOR_EDGE);
        let nearness = match top {
            Some(y) => (y - half) as f64 / (h - half) as f64,
            None => 1.0,
        };
        let bin = x * bins / w;
        sums[bin] += nearness;
        counts[bin] += 1;
    }
    sums.iter().zip(&counts).map(|(s, &n)| if n > 0 { s / n as f64 } else { 0.0 }).collect()
}

/// Per pixel: its hue, saturation and value (HSV, each in `[0, 1)` or `[0, 1]`); the pixel adds
/// its saturation to the hue bins either side of its hue, in proportion to the hue's distance
/// from their centres (around the circle), in its value bin, in the strips either side of its
/// column (in proportion to the column's distance from the strips' centres), so that a small
/// change of colour or a shift of a column moves weight smoothly between bins. The histogram is
/// divided by the pixel count, square-rooted (the Hellinger embedding, under which cosine
/// similarity is the Bhattacharyya coefficient) and scaled to unit L2 norm; an image with no
/// colour at all (greys only) maps to zeros.
///
/// Deterministic, batch-independent and weight-free. Grey floors and ceilings add nothing, so
/// the descriptor is the walls in view.
#[derive(Debug, Clone)]
pub struct HistogramEncoder {
    config: HistogramEncoderConfig,
}

impl HistogramEncoder {
    /// An encoder with a validated config.
    ///
    /// # Errors
    ///
    /// [`Error::InvalidConfig`] naming a field outside `1..=64` (`strips`, `bands`,
    /// `value_bins`), `1..=256` (`hue_bins`) or `0..=256` (`floor_line`).
    pub fn new(config: HistogramEncoderConfig) -> Result<Self> {
        for (field, v, min, max) in [
            ("strips", config.strips, 1, 64),
            ("bands", config.bands, 1, 64),
            ("hue_bins", config.hue_bins, 1, 256),
            ("value_bins", config.value_bins, 1, 64),
            ("floor_line", config.floor_line, 0, 256),
        ] {
            if !(min..=max).contains(&v) {
                return Err(Error::config(field, v, format!("must be in {min}..={max}")));
            }
        }
        Ok(Self { config })
    }

    /// The config.
    pub fn config(&self) -> &HistogramEncoderConfig {
        &self.config
    }

    /// The embedding of one image into `out` (of length [`Encoder::dim`]).
    pub fn embed(&self, image: &RgbImage, out: &mut [f32]) {
        let c = &self.config;
        let (strips, bands, hues, values) =
            (c.strips as usize, c.bands as usize, c.hue_bins as usize, c.value_bins as usize);
        let (w, h) = (image.width() as usize, image.height() as usize);
        let px = image.as_bytes();
        let mut hist = vec![0.0f64; strips * bands * hues * values];
        for y in 0..h {
            // 0 at the middle row, 1 at the top and bottom edges.
            let outer = ((y as f64 + 0.5) - h as f64 / 2.0).abs() / (h as f64 / 2.0);
            let ((b0, b1), fb) = soft_bin(outer * bands as f64 - 0.5, bands, false);
            for x in 0..w {
                let ((s0, s1), fs) = soft_bin((x as f64 + 0.5) / w as f64 * strips as f64 - 0.5, strips, false);
                let p = &px[(y * w + x) * 3..(y * w + x) * 3 + 3];
                let (hue, sat, val) = hsv(p);
                if sat == 0.0 {
                    continue;
                }
                let ((h0, h1), fh) = soft_bin(hue * hues as f64 - 0.5, hues, true);
                let v = ((val * values as f64) as usize).min(values - 1);
                for (s, ws) in [(s0, 1.0 - fs), (s1, fs)] {
                    for (b, wb) in [(b0, 1.0 - fb), (b1, fb)] {
                        for (hb, wh) in [(h0, 1.0 - fh), (h1, fh)] {
                            hist[((s * bands + b) * hues + hb) * values + v] += sat * ws * wb * wh;
                        }
                    }
                }
            }
        }
        let pixels = (w * h).max(1) as f64;
        let mut norm = 0.0;
        for v in &mut hist {
            *v = (*v / pixels).sqrt();
            norm += *v * *v;
        }
        let norm = norm.sqrt();
        let (out_hist, out_floor) = out.split_at_mut(hist.len());
        for (o, v) in out_hist.iter_mut().zip(&hist) {
            *o = if norm > 1e-12 { (v / norm) as f32 } else { 0.0 };
        }
        if c.floor_line > 0 {
            // Scaled so that the floor line's norm is at most 1, as the histograms' is.
            let scale = 1.0 / f64::from(c.floor_line).sqrt();
            for (o, v) in out_floor.iter_mut().zip(floor_line(image, c.floor_line as usize)) {
                *o = (v * scale) as f32;
            }
        }
    }
}

/// The two bins either side of the continuous position `t` (bin centres at 0, 1, ...) and the
/// weight of the second: linear interpolation, wrapping round for a circular axis, clamped to
/// the end bins otherwise.
fn soft_bin(t: f64, bins: usize, circular: bool) -> ((usize, usize), f64) {
    if circular {
        let t = t.rem_euclid(bins as f64);
        let lo = (t.floor() as usize).min(bins - 1);
        ((lo, (lo + 1) % bins), t - lo as f64)
    } else {
        let t = t.clamp(0.0, (bins - 1) as f64);
        let lo = (t.floor() as usize).min(bins - 1);
        ((lo, (lo + 1).min(bins - 1)), t - lo as f64)
    }
}

/// Hue in `[0, 1)`, saturation and value in `[0, 1]` of one RGB pixel.
fn hsv(p: &[u8]) -> (f64, f64, f64) {
    let (r, g, b) = (f64::from(p[0]) / 255.0, f64::from(p[1]) / 255.0, f64::from(p[2]) / 255.0);
    let max = r.max(g).max(b);
    let chroma = max - r.min(g).min(b);
    if chroma <= 0.0 {
        return (0.0, 0.0, max);
    }
    let sector = if max == r {
        ((g - b) / chroma).rem_euclid(6.0)
    } else if max == g {
        (b - r) / chroma + 2.0
    } else {
        (r - g) / chroma + 4.0
    };
    ((sector / 6.0).rem_euclid(1.0), chroma / max, max)
}

impl Encoder for HistogramEncoder {
    fn dim(&self) -> usize {
        let c = &self.config;
        (c.strips * c.bands * c.hue_bins * c.value_bins + c.floor_line) as usize
    }

    /// `hist-STRIPSxHUESxVALUES`, with `-bBANDS` appended when there is more than one band and
    /// `-fBINS` when there is a floor line.
    fn identity(&self) -> String {
        let c = &self.config;
        let bands = if c.bands > 1 { format!("-b{}", c.bands) } else { String::new() };
        let floor = if c.floor_line > 0 { format!("-f{}", c.floor_line) } else { String::new() };
        format!("hist-{}x{}x{}{bands}{floor}", c.strips, c.hue_bins, c.value_bins)
    }

    fn encode(&mut self, images: &[RgbImage]) -> Result<Array2<f32>> {
        Ok(crate::embed_each(images, self.dim(), |img, row| self.embed(img, row)))
    }

    fn preferred_batch_size(&self) -> usize {
        64
    }

    fn spec(&self) -> Option<serde_json::Value> {
        crate::stack::EncoderSpec::Histogram(self.config).to_json()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use minav_core::reward::cosine;
    use minav_core::testing::check_encoder;
    use proptest::prelude::*;

    /// Vertical stripes of two colours, each `period` pixels wide, shifted `shift` pixels.
    fn stripes(w: u32, h: u32, period: u32, shift: u32, a: [u8; 3], b: [u8; 3]) -> RgbImage {
        let data = (0..w * h).flat_map(|i| if ((i % w + shift) / period).is_multiple_of(2) { a } else { b }).collect();
        RgbImage::new(w, h, data).unwrap()
    }

    fn encode(enc: &mut HistogramEncoder, img: &RgbImage) -> Vec<f32> {
        enc.encode(std::slice::from_ref(img)).unwrap().row(0).to_vec()
    }

    #[test]
    fn passes_the_conformance_kit_and_names_its_config() {
        let mut enc = HistogramEncoder::new(HistogramEncoderConfig::default()).unwrap();
        assert_eq!((enc.dim(), enc.identity()), (192, "hist-4x16x3".to_string()));
        let imgs = vec![
            stripes(64, 48, 5, 0, [200, 30, 30], [20, 90, 200]),
            stripes(40, 40, 3, 1, [30, 200, 60], [90, 90, 90]),
            RgbImage::filled(20, 20, [5, 5, 5]).unwrap(),
        ];
        check_encoder(&mut enc, &imgs).unwrap();
        for bad in [
            HistogramEncoderConfig { strips: 0, ..Default::default() },
            HistogramEncoderConfig { hue_bins: 257, ..Default::default() },
            HistogramEncoderConfig { value_bins: 0, ..Default::default() },
            HistogramEncoderConfig { bands: 0, ..Default::default() },
        ] {
            assert!(matches!(HistogramEncoder::new(bad), Err(Error::InvalidConfig { .. })), "{bad:?}");
        }
    }

    #[test]
    fn greys_map_to_zero_and_colours_to_their_hue_bins() {
        let cfg = HistogramEncoderConfig { strips: 1, bands: 1, hue_bins: 6, value_bins: 1, floor_line: 0 };
        let mut enc = HistogramEncoder::new(cfg).unwrap();
        assert!(encode(&mut enc, &RgbImage::filled(8, 8, [120, 120, 120]).unwrap()).iter().all(|&v| v == 0.0));
        // Pure red has hue 0, half-way between the centres of bins 5 (hue 11/12) and 0 (1/12).
        let red = encode(&mut enc, &RgbImage::filled(8, 8, [255, 0, 0]).unwrap());
        let half = std::f32::consts::FRAC_1_SQRT_2;
        assert!((red[0] - half).abs() < 1e-6 && (red[5] - half).abs() < 1e-6, "{red:?}");
        // Pure green (hue 1/3) sits between bins 1 and 2; pure blue (2/3) between 3 and 4.
        let green = encode(&mut enc, &RgbImage::filled(8, 8, [0, 255, 0]).unwrap());
        assert!((green[1] - half).abs() < 1e-6 && (green[2] - half).abs() < 1e-6, "{green:?}");
        assert_eq!(cosine(&red, &green), 0.0);
    }

    #[test]
    fn strips_say_where_a_colour_is() {
        let cfg = HistogramEncoderConfig { strips: 2, bands: 1, hue_bins: 6, value_bins: 1, floor_line: 0 };
        let mut enc = HistogramEncoder::new(cfg).unwrap();
        // Red on the left half, grey on the right: all weight in the left strip's bins ...
        let data: Vec<u8> = (0..16 * 4).flat_map(|i| if i % 16 < 8 { [255, 0, 0] } else { [100, 100, 100] }).collect();
        let left = encode(&mut enc, &RgbImage::new(16, 4, data.clone()).unwrap());
        let in_left: f32 = left[..6].iter().map(|v| v * v).sum();
        assert!(in_left > 0.8, "{left:?}");
        // ... and mirrored, in the right strip's.
        let mirrored: Vec<u8> =
            (0..16 * 4).flat_map(|i| if i % 16 >= 8 { [255, 0, 0] } else { [100, 100, 100] }).collect();
        let right = encode(&mut enc, &RgbImage::new(16, 4, mirrored).unwrap());
        assert!((right[6..].iter().map(|v| v * v).sum::<f32>() - in_left).abs() < 1e-6, "{right:?}");
    }

    #[test]
    fn bands_say_how_far_from_the_middle_row_a_colour_is() {
        let cfg = HistogramEncoderConfig { strips: 1, bands: 2, hue_bins: 6, value_bins: 1, floor_line: 0 };
        let mut enc = HistogramEncoder::new(cfg).unwrap();
        assert_eq!((enc.dim(), enc.identity()), (12, "hist-1x6x1-b2".to_string()));
        // A red strip around the middle row (a far wall) against red from top to bottom (a near one).
        let band = |rows: std::ops::Range<u32>| -> RgbImage {
            let data =
                (0..16 * 16).flat_map(|i| if rows.contains(&(i / 16)) { [255, 0, 0] } else { [90, 90, 90] }).collect();
            RgbImage::new(16, 16, data).unwrap()
        };
        let (far, near) = (encode(&mut enc, &band(6..10)), encode(&mut enc, &band(0..16)));
        let inner = |e: &[f32]| e[..6].iter().map(|v| v * v).sum::<f32>();
        assert!(inner(&far) > 0.95 && inner(&near) < 0.7, "far {far:?} near {near:?}");
        assert!(cosine(&far, &near) < 0.9);
        // One band is the plain histogram, whose far and near views are the same.
        let mut plain = HistogramEncoder::new(HistogramEncoderConfig { bands: 1, ..cfg }).unwrap();
        assert!(cosine(&encode(&mut plain, &band(6..10)), &encode(&mut plain, &band(0..16))) > 0.999);
    }

    /// A 16x16 view: ceiling above row 8, floor below, and in columns `wall` a red wall whose
    /// foot is row `foot` (its lowest row; the floor begins below it) and whose top mirrors it.
    fn wall_view(wall: std::ops::Range<u32>, foot: u32) -> RgbImage {
        let data = (0..16 * 16)
            .flat_map(|i| {
                let (x, y) = (i % 16, i / 16);
                if wall.contains(&x) && y <= foot && y >= 15 - foot {
                    [200, 40, 40]
                } else if y < 8 {
                    [210, 210, 220]
                } else {
                    // A shaded floor, a step of 3 per row: under the edge threshold.
                    [60 + y as u8, 55 + y as u8, 50 + y as u8]
                }
            })
            .collect();
        RgbImage::new(16, 16, data).unwrap()
    }

    #[test]
    fn the_floor_line_is_the_nearness_of_the_wall_in_each_bin() {
        // Wall in the left half with its foot at row 11: the floor begins at row 12, 4 of the
        // lower half's 8 rows below the middle row.
        let line = floor_line(&wall_view(0..8, 11), 2);
        assert_eq!(line, vec![0.5, 0.0], "the right half sees the floor meet the ceiling at the horizon");
        // A wall that fills the lower half: nearness 1; a foot at the middle row: 1/8.
        assert_eq!(floor_line(&wall_view(0..16, 15), 1), vec![1.0]);
        assert_eq!(floor_line(&wall_view(0..16, 8), 4), vec![0.125; 4]);
        // Bins average their columns: a wall over a quarter of a bin.
        assert_eq!(floor_line(&wall_view(0..2, 11), 2), vec![0.125, 0.0]);
        // No bins, and more bins than columns.
        assert!(floor_line(&wall_view(0..16, 11), 0).is_empty());
        let fine = floor_line(&wall_view(0..16, 11), 32);
        assert_eq!(fine.iter().filter(|&&v| v == 0.5).count(), 16, "{fine:?}");
        // A nearer wall reads nearer.
        let steps: Vec<f64> = (8..16).map(|foot| floor_line(&wall_view(0..16, foot), 1)[0]).collect();
        assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    }

    #[test]
    fn the_floor_line_is_appended_to_the_histograms() {
        let cfg = HistogramEncoderConfig { floor_line: 4, ..Default::default() };
        let mut enc = HistogramEncoder::new(cfg).unwrap();
        assert_eq!((enc.dim(), enc.identity()), (196, "hist-4x16x3-f4".to_string()));
        let mut plain = HistogramEncoder::new(HistogramEncoderConfig::default()).unwrap();
        let (near, far) = (wall_view(0..16, 14), wall_view(0..16, 9));
        let (e_near, e_far) = (encode(&mut enc, &near), encode(&mut enc, &far));
        // The histograms are the plain encoder's; the floor line follows, scaled by 1/sqrt(4).
        assert_eq!(&e_near[..192], encode(&mut plain, &near).as_slice());
        assert_eq!(&e_near[192..], &[0.4375; 4], "nearness 7/8, halved");
        assert_eq!(&e_far[192..], &[0.125; 4], "nearness 2/8, halved");
        assert!(cosine(&e_near, &e_far) < cosine(&encode(&mut plain, &near), &encode(&mut plain, &far)));
        let too_many = HistogramEncoderConfig { floor_line: 257, ..Default::default() };
        assert!(matches!(HistogramEncoder::new(too_many), Err(Error::InvalidConfig { .. })));
        check_encoder(&mut enc, &[near, far, RgbImage::filled(3, 1, [9, 9, 9]).unwrap()]).unwrap();
    }

    #[test]
    fn a_small_shift_changes_the_histogram_less_than_the_pixel_grid() {
        use crate::{PixelEncoder, PixelEncoderConfig};
        let (a, b) = ([200, 40, 40], [40, 60, 200]);
        let (base, shifted) = (stripes(64, 64, 4, 0, a, b), stripes(64, 64, 4, 4, a, b));
        let mut hist = HistogramEncoder::new(HistogramEncoderConfig::default()).unwrap();
        let hist_cos = cosine(&encode(&mut hist, &base), &encode(&mut hist, &shifted));
        let mut pixel = PixelEncoder::new(PixelEncoderConfig { width: 16, height: 16, color: true }).unwrap();
        let p = pixel.encode(&[base, shifted]).unwrap();
        let pixel_cos = cosine(p.row(0).as_slice().unwrap(), p.row(1).as_slice().unwrap());
        assert!(hist_cos > 0.99, "histogram cosine {hist_cos}");
        assert!(pixel_cos < 0.0, "pixel cosine {pixel_cos}: one stripe's width flips every cell");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Every embedding's histograms are finite, non-negative and of unit norm, or all zeros
        /// for an image without colour; its floor line lies in `[0, 1/sqrt(bins)]`.
        #[test]
        fn embeddings_are_unit_or_zero(
            (w, h, data) in (1u32..12, 1u32..12).prop_flat_map(|(w, h)| {
                (Just(w), Just(h), proptest::collection::vec(any::<u8>(), (w * h * 3) as usize))
            }),
            strips in 1u32..5, bands in 1u32..4, hue_bins in 1u32..20, value_bins in 1u32..4,
            floor_line in 0u32..6,
        ) {
            let config = HistogramEncoderConfig { strips, bands, hue_bins, value_bins, floor_line };
            let mut enc = HistogramEncoder::new(config).unwrap();
            let coloured = data.chunks(3).any(|p| p[0] != p[1] || p[1] != p[2]);
            let e = encode(&mut enc, &RgbImage::new(w, h, data).unwrap());
            prop_assert!(e.iter().all(|v| v.is_finite() && *v >= 0.0));
            // The floor line's entries are nearnesses in [0, 1] scaled by 1/sqrt(bins).
            let (e, floor) = e.split_at(e.len() - floor_line as usize);
            let top = 1.0 / (floor_line as f32).sqrt() + 1e-6;
            prop_assert!(floor.iter().all(|&v| v <= top), "{:?}", floor);
            let norm: f32 = e.iter().map(|v| v * v).sum::<f32>().sqrt();
            if coloured {
                prop_assert!((norm - 1.0).abs() < 1e-5, "norm {}", norm);
            } else {
                prop_assert_eq!(norm, 0.0);
            }
        }
    }
}
