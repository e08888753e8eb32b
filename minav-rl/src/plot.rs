//! PNG plots in a small bitmap font: the training curves in a run's `metrics.jsonl` (one image
//! per metric, the value against the step, with the axis ranges written on it), and line and
//! bar charts with ticks and a legend for results ([`render_lines`], [`render_bars`]; the
//! figures in `docs/figures/` are drawn with them).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use minav_core::{Error, Result, RgbImage};
use serde::{Deserialize, Serialize};

/// Every numeric field of every line of a JSON Lines metrics log, as `(step, value)` series
/// keyed by field name (`step` itself excluded). Non-finite values are skipped.
///
/// # Errors
///
/// [`Error::Io`] if the file cannot be read; [`Error::Corrupt`] naming the line (by its byte
/// offset) that is not a JSON object with a numeric `step`.
pub fn read_metrics(path: &Path) -> Result<BTreeMap<String, Vec<(f64, f64)>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut offset = 0u64;
    for line in text.split_inclusive('\n') {
        let here = offset;
        offset += line.len() as u64;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let corrupt = |reason: String| Error::Corrupt { path: path.to_path_buf(), offset: here, reason };
        let value: serde_json::Value = serde_json::from_str(line).map_err(|e| corrupt(format!("not JSON: {e}")))?;
        let obj = value.as_object().ok_or_else(|| corrupt("not a JSON object".into()))?;
        let step =
            obj.get("step").and_then(serde_json::Value::as_f64).ok_or_else(|| corrupt("no numeric `step`".into()))?;
        for (k, v) in obj {
            if let (false, Some(v)) = (k == "step", v.as_f64())
                && v.is_finite()
            {
                series.entry(k.clone()).or_default().push((step, v));
            }
        }
    }
    Ok(series)
}

/// 3x5 glyphs, one row per 3 bits from the top, for the characters a plot label needs.
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '_' => [0, 0, 0, 0, 7],
        ':' => [0, 2, 0, 2, 0],
        '/' => [1, 1, 2, 4, 4],
        '%' => [4, 1, 2, 4, 1],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        ',' => [0, 0, 0, 2, 4],
        ';' => [0, 2, 0, 2, 4],
        '=' => [0, 7, 0, 7, 0],
        '<' => [1, 2, 4, 2, 1],
        '>' => [4, 2, 1, 2, 4],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [7, 4, 4, 4, 7],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [7, 4, 5, 5, 7],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 7],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [7, 5, 5, 5, 7],
        'P' => [7, 5, 7, 4, 4],
        'Q' => [7, 5, 5, 7, 1],
        'R' => [7, 5, 6, 5, 5],
        'S' => [7, 4, 7, 1, 7],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        _ => [0; 5],
    }
}

/// The pixels of the straight segment from `(x0, y0)` to `(x1, y1)`, both ends included, one
/// per step along its longer axis.
fn segment((x0, y0): (i64, i64), (x1, y1): (i64, i64)) -> impl Iterator<Item = (i64, i64)> {
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
    (0..=steps).map(move |s| (x0 + (x1 - x0) * s / steps, y0 + (y1 - y0) * s / steps))
}

struct Canvas {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, rgb: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&rgb);
        }
    }

    fn line(&mut self, from: (i64, i64), to: (i64, i64), rgb: [u8; 3]) {
        for (x, y) in segment(from, to) {
            self.set(x, y, rgb);
        }
    }

    /// A line two pixels thick; with `dash`, drawn in dashes of 6 pixels and gaps of 4,
    /// `dash` counting the pixels stepped so far (so a polyline's dashes run on across its
    /// segments).
    fn thick_line(&mut self, from: (i64, i64), to: (i64, i64), rgb: [u8; 3], mut dash: Option<&mut i64>) {
        for (x, y) in segment(from, to) {
            if let Some(n) = dash.as_deref_mut() {
                *n += 1;
                if *n % 10 >= 6 {
                    continue;
                }
            }
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                self.set(x + dx, y + dy, rgb);
            }
        }
    }

    /// Every pixel from `(x0, y0)` to `(x1, y1)`, both corners included.
    fn fill_rect(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), rgb: [u8; 3]) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, rgb);
            }
        }
    }

    /// Text at 2x scale with its top-left corner at (x, y).
    fn text(&mut self, x: i64, y: i64, text: &str, rgb: [u8; 3]) {
        for (i, c) in text.chars().enumerate() {
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.set(x + i as i64 * 8 + col * 2 + dx, y + row as i64 * 2 + dy, rgb);
                        }
                    }
                }
            }
        }
    }
}

/// Short text for an axis value: 4 significant digits, exponent form outside [1e-3, 1e5).
fn label(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-3 || v.abs() >= 1e5) { format!("{v:.2e}") } else { format!("{v:.4}") }
}

/// Margin around the plot area, in pixels: left, right, top, bottom.
const MARGIN: (usize, usize, usize, usize) = (90, 16, 28, 28);

/// The pixel of `(x, y)` inside the plot area of a `width` x `height` image with the given
/// data ranges (a constant range is widened so it draws in the middle).
pub fn to_pixel(
    (x, y): (f64, f64),
    (x_min, x_max): (f64, f64),
    (y_min, y_max): (f64, f64),
    width: usize,
    height: usize,
) -> (i64, i64) {
    let (l, r, t, b) = MARGIN;
    let (pw, ph) = ((width - l - r) as f64, (height - t - b) as f64);
    let fx = if x_max > x_min { (x - x_min) / (x_max - x_min) } else { 0.5 };
    let fy = if y_max > y_min { (y - y_min) / (y_max - y_min) } else { 0.5 };
    ((l as f64 + fx * pw).round() as i64, (t as f64 + (1.0 - fy) * ph).round() as i64)
}

/// A `width` x `height` line plot of `points` (sorted by x on the way in) titled `title`.
///
/// # Errors
///
/// [`Error::InvalidConfig`] if the image is smaller than 160 x 100.
pub fn render_curve(title: &str, points: &[(f64, f64)], width: u32, height: u32) -> Result<RgbImage> {
    if width < 160 || height < 100 {
        return Err(Error::config("plot size", format!("{width}x{height}"), "must be at least 160x100"));
    }
    let (w, h) = (width as usize, height as usize);
    let mut c = Canvas { width: w, height: h, data: vec![255; w * h * 3] };
    let mut pts = points.to_vec();
    pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    let range = |f: fn(&(f64, f64)) -> f64| {
        pts.iter().map(f).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
    };
    let (xr, yr) = if pts.is_empty() { ((0.0, 1.0), (0.0, 1.0)) } else { (range(|p| p.0), range(|p| p.1)) };
    let (l, r, t, b) = MARGIN;
    let axis = [90, 90, 90];
    c.line((l as i64, t as i64), (l as i64, (h - b) as i64), axis);
    c.line((l as i64, (h - b) as i64), ((w - r) as i64, (h - b) as i64), axis);
    let ink = [20, 80, 200];
    let mut last = None;
    for &p in &pts {
        let q = to_pixel(p, xr, yr, w, h);
        match last {
            Some(prev) => c.line(prev, q, ink),
            None => c.set(q.0, q.1, ink),
        }
        last = Some(q);
    }
    let dark = [0, 0, 0];
    c.text(l as i64, 8, title, dark);
    c.text(4, t as i64, &label(yr.1), dark);
    c.text(4, (h - b) as i64 - 10, &label(yr.0), dark);
    c.text(l as i64, (h - b) as i64 + 8, &label(xr.0), dark);
    let right = label(xr.1);
    c.text((w - r) as i64 - right.len() as i64 * 8, (h - b) as i64 + 8, &right, dark);
    RgbImage::new(width, height, c.data)
}

/// Writes an RGB image as an 8-bit PNG.
///
/// # Errors
///
/// [`Error::Io`] naming the file.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), image.width(), image.height());
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let io = |e: png::EncodingError| Error::io(path, std::io::Error::other(e));
    let mut w = enc.write_header().map_err(io)?;
    w.write_image_data(image.as_bytes()).map_err(io)?;
    w.finish().map_err(io)
}

/// Writes `run/plots/<metric>.png` (640 x 360) for every metric in `run/metrics.jsonl` and
/// returns the files written.
///
/// # Errors
///
/// Those of [`read_metrics`] and [`write_png`].
pub fn write_curves(run: &Path) -> Result<Vec<PathBuf>> {
    let series = read_metrics(&run.join("metrics.jsonl"))?;
    let dir = run.join("plots");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let mut written = Vec::new();
    for (name, points) in &series {
        let safe: String = name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
        let path = dir.join(format!("{safe}.png"));
        write_png(&path, &render_curve(name, points, 640, 360)?)?;
        written.push(path);
    }
    Ok(written)
}

/// How a [`Series`] is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LineStyle {
    /// A solid line through the points, each marked.
    #[default]
    Solid,
    /// A dashed line through the points, each marked.
    Dashed,
    /// The points alone (a scatter).
    Points,
}

/// One named series of a [`LineChart`]: `y[i]` at `x[i]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Series {
    /// The legend's name for it.
    pub name: String,
    /// The x values, in the order they are joined.
    pub x: Vec<f64>,
    /// The y values, one per x.
    pub y: Vec<f64>,
    /// Its colour, RGB.
    pub color: [u8; 3],
    /// How it is drawn. Default solid.
    #[serde(default)]
    pub style: LineStyle,
}

/// A line chart (or scatter) of several series on shared axes, with a legend on the right.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineChart {
    /// Written above the plot.
    pub title: String,
    /// Written under the x axis.
    #[serde(default)]
    pub x_label: String,
    /// Written above the y axis.
    #[serde(default)]
    pub y_label: String,
    /// The x axis's range; default: the data's, widened to round ticks.
    #[serde(default)]
    pub x_range: Option<[f64; 2]>,
    /// The y axis's range; default: the data's, widened to round ticks.
    #[serde(default)]
    pub y_range: Option<[f64; 2]>,
    /// What is drawn, in order (later series over earlier ones).
    pub series: Vec<Series>,
}

/// One named series of a [`BarChart`]: a bar per group.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BarSeries {
    /// The legend's name for it.
    pub name: String,
    /// One value per group.
    pub values: Vec<f64>,
    /// Error bars (half-lengths, drawn from value - e to value + e): none, or one per group.
    #[serde(default)]
    pub errors: Vec<f64>,
    /// Its colour, RGB.
    pub color: [u8; 3],
}

/// Grouped bars: for each group (labelled under the x axis) one bar per series, side by side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BarChart {
    /// Written above the plot.
    pub title: String,
    /// Written above the y axis.
    #[serde(default)]
    pub y_label: String,
    /// The groups' labels, left to right.
    pub groups: Vec<String>,
    /// The y axis's range; default: from 0 (or the lowest bar, if below) to the highest bar or
    /// error bar, widened to round ticks.
    #[serde(default)]
    pub y_range: Option<[f64; 2]>,
    /// The bars of each group, in this order.
    pub series: Vec<BarSeries>,
}

/// Round tick positions covering `[lo, hi]` about `target` apart in count: a step of 1, 2 or 5
/// times a power of ten, and the range widened outwards to multiples of it. Returns the
/// widened range and the ticks (first and last at its ends). A range with `lo == hi` is
/// widened by one either side; one that is not finite gives `[0, 1]`, and one too narrow for
/// its magnitude to hold round ticks (over 10,000 of them) its own two ends.
pub fn nice_ticks(lo: f64, hi: f64, target: usize) -> ((f64, f64), Vec<f64>) {
    if !(lo.is_finite() && hi.is_finite()) {
        return ((0.0, 1.0), vec![0.0, 1.0]);
    }
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo - 1.0, lo + 1.0) };
    let raw = (hi - lo) / target.max(1) as f64;
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].into_iter().map(|m| m * magnitude).find(|&s| s >= raw).unwrap_or(10.0 * magnitude);
    // A bound within a rounding error of a tick is on it (0.6 / 0.2 is 2.9999999999999996).
    let (first, last) = ((lo / step + 1e-9).floor(), (hi / step - 1e-9).ceil());
    if !(step > 0.0 && step.is_finite() && last - first <= 10_000.0 && first.abs() < 1e15 && last.abs() < 1e15) {
        return ((lo, hi), vec![lo, hi]);
    }
    let (first, last) = (first as i64, last as i64);
    let ticks: Vec<f64> = (first..=last).map(|k| k as f64 * step).collect();
    ((ticks[0], ticks[ticks.len() - 1]), ticks)
}

/// The ticks [`nice_ticks`] would put on `[lo, hi]`, but only those inside it (within a
/// rounding error): for an axis whose range is given.
fn ticks_within(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let (_, ticks) = nice_ticks(lo, hi, target);
    let slack = 1e-9 * (hi - lo);
    ticks.into_iter().filter(|t| *t >= lo - slack && *t <= hi + slack).collect()
}

/// A tick's text: as many decimals as the step between ticks needs.
fn tick_label(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    let text = format!("{v:.decimals$}");
    if text.trim_start_matches('-').chars().all(|c| c == '0' || c == '.') {
        format!("{:.decimals$}", 0.0)
    } else {
        text
    }
}

/// Where the plot area of a chart lies in its image, and the data ranges it spans.
struct Frame {
    left: i64,
    right: i64,
    top: i64,
    bottom: i64,
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    fn px(&self, x: f64, y: f64) -> (i64, i64) {
        let fx = (x - self.x.0) / (self.x.1 - self.x.0);
        let fy = (y - self.y.0) / (self.y.1 - self.y.0);
        (
            (self.left as f64 + fx * (self.right - self.left) as f64).round() as i64,
            (self.bottom as f64 - fy * (self.bottom - self.top) as f64).round() as i64,
        )
    }
}

const INK: [u8; 3] = [0, 0, 0];
const AXIS: [u8; 3] = [90, 90, 90];
const GRID: [u8; 3] = [228, 228, 228];
/// Pixels per character of [`Canvas::text`].
const CHAR_W: i64 = 8;

fn check_range(field: &'static str, range: Option<[f64; 2]>) -> Result<()> {
    match range {
        Some([lo, hi]) if !(lo.is_finite() && hi.is_finite() && lo < hi) => {
            Err(Error::config(field, [lo, hi], "must be two finite numbers, the first below the second"))
        }
        _ => Ok(()),
    }
}

fn check_size(width: u32, height: u32) -> Result<()> {
    if width < 320 || height < 200 {
        return Err(Error::config("chart size", format!("{width}x{height}"), "must be at least 320x200"));
    }
    Ok(())
}

/// The range of `values` (which the caller has checked are finite), or `None` if there are none.
fn span(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    values.fold(None, |acc, v| match acc {
        None => Some((v, v)),
        Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
    })
}

/// The canvas and frame of a chart with a legend of `names`, its axes and grid drawn.
fn axes(
    (width, height): (u32, u32),
    (title, x_label, y_label): (&str, &str, &str),
    (x, y): ((f64, f64), (f64, f64)),
    names: &[&str],
    (x_ticks, widen_y): (bool, bool),
) -> (Canvas, Frame) {
    let (w, h) = (width as usize, height as usize);
    let mut c = Canvas { width: w, height: h, data: vec![255; w * h * 3] };
    let ((y0, y1), y_ticks) = if widen_y { nice_ticks(y.0, y.1, 5) } else { (y, ticks_within(y.0, y.1, 5)) };
    let y_step = y_ticks.get(1).map_or(1.0, |t| t - y_ticks[0]);
    let y_text: Vec<String> = y_ticks.iter().map(|&t| tick_label(t, y_step)).collect();
    let widest_y = y_text.iter().map(String::len).max().unwrap_or(1) as i64;
    let legend = names.iter().map(|n| n.len()).max().map_or(0, |n| 28 + n as i64 * CHAR_W);
    let frame = Frame {
        left: 12 + widest_y * CHAR_W,
        right: w as i64 - 16 - legend,
        top: 44,
        bottom: h as i64 - if x_label.is_empty() { 28 } else { 44 },
        x,
        y: (y0, y1),
    };
    for (t, text) in y_ticks.iter().zip(&y_text) {
        let (_, py) = frame.px(x.0, *t);
        c.line((frame.left, py), (frame.right, py), GRID);
        c.text(frame.left - 6 - text.len() as i64 * CHAR_W, py - 5, text, INK);
    }
    if x_ticks {
        let ticks = ticks_within(x.0, x.1, 6);
        let step = ticks.get(1).map_or(1.0, |t| t - ticks[0]);
        for t in ticks {
            let (px, _) = frame.px(t, y0);
            c.line((px, frame.bottom), (px, frame.bottom + 4), AXIS);
            let text = tick_label(t, step);
            c.text(px - text.len() as i64 * CHAR_W / 2, frame.bottom + 8, &text, INK);
        }
    }
    c.line((frame.left, frame.top), (frame.left, frame.bottom), AXIS);
    c.line((frame.left, frame.bottom), (frame.right, frame.bottom), AXIS);
    c.text(frame.left, 8, title, INK);
    c.text(4, 26, y_label, INK);
    let centre = (frame.left + frame.right) / 2;
    c.text(centre - x_label.len() as i64 * CHAR_W / 2, h as i64 - 18, x_label, INK);
    (c, frame)
}

/// The legend's entries on the right of the plot area: a swatch drawn by `swatch` at its
/// top-left corner, then the name.
fn legend(c: &mut Canvas, frame: &Frame, names: &[&str], mut swatch: impl FnMut(&mut Canvas, usize, i64, i64)) {
    for (i, name) in names.iter().enumerate() {
        let (x, y) = (frame.right + 12, frame.top + i as i64 * 18);
        swatch(c, i, x, y);
        c.text(x + 22, y, name, INK);
    }
}

/// A `width` x `height` line chart (at least 320 x 200).
///
/// # Errors
///
/// [`Error::InvalidConfig`] naming the series whose `x` and `y` differ in length or hold a
/// value that is not finite, a range that is not two increasing finite numbers, a chart with
/// no point to draw without ranges, or an image under 320 x 200.
pub fn render_lines(chart: &LineChart, width: u32, height: u32) -> Result<RgbImage> {
    check_size(width, height)?;
    check_range("x_range", chart.x_range)?;
    check_range("y_range", chart.y_range)?;
    for s in &chart.series {
        if s.x.len() != s.y.len() {
            return Err(Error::config(
                "series",
                &s.name,
                format!("has {} x values and {} y values", s.x.len(), s.y.len()),
            ));
        }
        if let Some(v) = s.x.iter().chain(&s.y).find(|v| !v.is_finite()) {
            return Err(Error::config("series", &s.name, format!("holds {v}: every value must be finite")));
        }
    }
    let data = |f: fn(&Series) -> &Vec<f64>| span(chart.series.iter().flat_map(|s| f(s).iter().copied()));
    let x = match (chart.x_range, data(|s| &s.x)) {
        (Some([lo, hi]), _) => (lo, hi),
        (None, Some((lo, hi))) => nice_ticks(lo, hi, 6).0,
        (None, None) => return Err(Error::config("series", "", "hold no point, and no x_range is given")),
    };
    let y = chart.y_range.map(|[a, b]| (a, b)).or_else(|| data(|s| &s.y)).unwrap_or((0.0, 1.0));
    let names: Vec<&str> = chart.series.iter().map(|s| s.name.as_str()).collect();
    let (mut c, frame) = axes(
        (width, height),
        (&chart.title, &chart.x_label, &chart.y_label),
        (x, y),
        &names,
        (true, chart.y_range.is_none()),
    );
    for s in &chart.series {
        let points: Vec<(i64, i64)> = s.x.iter().zip(&s.y).map(|(&x, &y)| frame.px(x, y)).collect();
        if s.style != LineStyle::Points {
            let mut drawn = 0;
            for pair in points.windows(2) {
                c.thick_line(pair[0], pair[1], s.color, (s.style == LineStyle::Dashed).then_some(&mut drawn));
            }
        }
        let half = if s.style == LineStyle::Points { 3 } else { 2 };
        for &(px, py) in &points {
            c.fill_rect((px - half, py - half), (px + half, py + half), s.color);
        }
    }
    legend(&mut c, &frame, &names, |c, i, x, y| {
        let s = &chart.series[i];
        match s.style {
            LineStyle::Points => c.fill_rect((x + 5, y + 2), (x + 11, y + 8), s.color),
            style => {
                let mut drawn = 0;
                c.thick_line((x, y + 4), (x + 16, y + 4), s.color, (style == LineStyle::Dashed).then_some(&mut drawn));
            }
        }
    });
    RgbImage::new(width, height, c.data)
}

/// A `width` x `height` chart of grouped bars (at least 320 x 200).
///
/// # Errors
///
/// [`Error::InvalidConfig`] naming the series whose values or errors are not one per group or
/// not finite (errors must also not be negative), a chart with no group, a `y_range` that is
/// not two increasing finite numbers, or an image under 320 x 200.
pub fn render_bars(chart: &BarChart, width: u32, height: u32) -> Result<RgbImage> {
    check_size(width, height)?;
    check_range("y_range", chart.y_range)?;
    let groups = chart.groups.len();
    if groups == 0 {
        return Err(Error::config("groups", &chart.title, "a bar chart needs at least one group"));
    }
    for s in &chart.series {
        if s.values.len() != groups || !(s.errors.is_empty() || s.errors.len() == groups) {
            return Err(Error::config(
                "series",
                &s.name,
                format!(
                    "has {} values and {} errors for {groups} groups (errors: none or one per group)",
                    s.values.len(),
                    s.errors.len()
                ),
            ));
        }
        if let Some(v) = s.values.iter().chain(&s.errors).find(|v| !v.is_finite()) {
            return Err(Error::config("series", &s.name, format!("holds {v}: every value must be finite")));
        }
        if let Some(e) = s.errors.iter().find(|e| **e < 0.0) {
            return Err(Error::config("series", &s.name, format!("has the error {e}: errors must be >= 0")));
        }
    }
    let error = |s: &BarSeries, g: usize| s.errors.get(g).copied().unwrap_or(0.0);
    let tops = chart.series.iter().flat_map(|s| (0..groups).map(move |g| (s, g)));
    let y = chart.y_range.map(|[a, b]| (a, b)).unwrap_or_else(|| {
        let (lo, hi) =
            span(tops.flat_map(|(s, g)| [s.values[g] - error(s, g), s.values[g] + error(s, g)])).unwrap_or((0.0, 1.0));
        (lo.min(0.0), hi.max(0.0))
    });
    let names: Vec<&str> = chart.series.iter().map(|s| s.name.as_str()).collect();
    let (mut c, frame) = axes(
        (width, height),
        (&chart.title, "", &chart.y_label),
        ((0.0, groups as f64), y),
        &names,
        (false, chart.y_range.is_none()),
    );
    let (y0, y1) = frame.y;
    let base = frame.px(0.0, y0.max(0.0).min(y1)).1;
    let slot = (frame.right - frame.left) as f64 / groups as f64;
    let bar = (slot * 0.8 / chart.series.len().max(1) as f64).max(1.0);
    for (g, label) in chart.groups.iter().enumerate() {
        let left = frame.left as f64 + g as f64 * slot + slot * 0.1;
        for (k, s) in chart.series.iter().enumerate() {
            let (x0, x1) = ((left + k as f64 * bar).round() as i64, (left + (k + 1) as f64 * bar).round() as i64 - 2);
            let top = frame.px(0.0, s.values[g].clamp(y0, y1)).1;
            c.fill_rect((x0, top.min(base)), (x1, top.max(base)), s.color);
            let e = error(s, g);
            if e > 0.0 {
                let mid = (x0 + x1) / 2;
                let (hi, lo) = (frame.px(0.0, (s.values[g] + e).min(y1)).1, frame.px(0.0, (s.values[g] - e).max(y0)).1);
                c.line((mid, hi), (mid, lo), INK);
                c.line((mid - 3, hi), (mid + 3, hi), INK);
                c.line((mid - 3, lo), (mid + 3, lo), INK);
            }
        }
        let centre = (frame.left as f64 + (g as f64 + 0.5) * slot).round() as i64;
        c.text(centre - label.len() as i64 * CHAR_W / 2, frame.bottom + 8, label, INK);
    }
    legend(&mut c, &frame, &names, |c, i, x, y| c.fill_rect((x + 2, y), (x + 14, y + 9), chart.series[i].color));
    RgbImage::new(width, height, c.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rising_line_is_drawn_corner_to_corner() {
        let pts: Vec<(f64, f64)> = (0..=10).map(|i| (f64::from(i) * 100.0, f64::from(i))).collect();
        let img = render_curve("critic_loss", &pts, 320, 200).unwrap();
        let ink = |(x, y): (i64, i64)| {
            let i = (y as usize * 320 + x as usize) * 3;
            img.as_bytes()[i..i + 3] == [20, 80, 200]
        };
        let (xr, yr) = ((0.0, 1000.0), (0.0, 10.0));
        for &p in &pts {
            assert!(ink(to_pixel(p, xr, yr, 320, 200)), "{p:?}");
        }
        // Bottom-left and top-right corners of the plot area.
        assert_eq!(to_pixel((0.0, 0.0), xr, yr, 320, 200), (90, 172));
        assert_eq!(to_pixel((1000.0, 10.0), xr, yr, 320, 200), (304, 28));
        // Nothing is drawn far above the line at the start.
        assert!(!ink(to_pixel((0.0, 9.0), xr, yr, 320, 200)));
    }

    #[test]
    fn labels_are_short() {
        assert_eq!(label(0.5), "0.5000");
        assert_eq!(label(123456.0), "1.23e5");
        assert_eq!(label(-0.00001), "-1.00e-5");
    }

    #[test]
    fn curves_are_written_per_metric_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let log = dir.path().join("metrics.jsonl");
        std::fs::write(
            &log,
            "{\"step\":1,\"critic_loss\":2.0,\"lambda\":0.1}\n{\"step\":2,\"critic_loss\":1.5,\"lambda\":0.2}\n",
        )
        .unwrap();
        let files = write_curves(dir.path()).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().to_string()).collect();
        assert_eq!(names, ["critic_loss.png", "lambda.png"]);
        let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&files[0]).unwrap()));
        let info = decoder.read_info().unwrap().info().clone();
        assert_eq!((info.width, info.height), (640, 360));
        std::fs::write(&log, "{\"step\":1,\"x\":2}\n{\"step\":2,\n").unwrap();
        let e = read_metrics(&log).unwrap_err().to_string();
        assert!(e.contains("metrics.jsonl") && e.contains("byte 17"), "{e}");
        assert!(render_curve("x", &[], 100, 50).is_err());
    }

    fn colour_at(img: &RgbImage, (x, y): (i64, i64)) -> [u8; 3] {
        let i = (y as usize * img.width() as usize + x as usize) * 3;
        img.as_bytes()[i..i + 3].try_into().unwrap()
    }

    proptest::proptest! {
        #[test]
        fn nice_ticks_cover_the_range_in_round_even_steps(lo in -1e6f64..1e6, width in 1e-3f64..1e6, target in 2usize..10) {
            let hi = lo + width;
            let ((a, b), ticks) = nice_ticks(lo, hi, target);
            let slack = 1e-9 * (hi - lo);
            proptest::prop_assert!(a <= lo + slack && b >= hi - slack, "{a}..{b} does not cover {lo}..{hi}");
            // Round bounds stay put: no empty step is added outside them.
            let step = ticks[1] - ticks[0];
            proptest::prop_assert!(lo - a < step && b - hi < step, "{a}..{b} for {lo}..{hi}, step {step}");
            proptest::prop_assert_eq!((ticks[0], *ticks.last().unwrap()), (a, b));
            proptest::prop_assert!(ticks.len() >= 2 && ticks.len() <= 2 * target + 3, "{} ticks for {target}", ticks.len());
            let mantissa = step / 10f64.powf(step.log10().floor());
            proptest::prop_assert!([1.0, 2.0, 5.0, 10.0].iter().any(|m| (mantissa - m).abs() < 1e-6), "step {step}");
            for pair in ticks.windows(2) {
                proptest::prop_assert!(((pair[1] - pair[0]) - step).abs() <= 1e-9 * step.max(b.abs()), "{ticks:?}");
            }
        }
    }

    #[test]
    fn round_ranges_keep_their_bounds_and_given_ranges_their_ticks_inside() {
        assert_eq!(nice_ticks(0.0, 60.0, 5), ((0.0, 60.0), vec![0.0, 20.0, 40.0, 60.0]));
        assert_eq!(nice_ticks(0.0, 1.0, 5).0, (0.0, 1.0));
        assert_eq!(nice_ticks(15_000.0, 90_000.0, 6).0, (0.0, 100_000.0));
        assert_eq!(ticks_within(10_000.0, 95_000.0, 6), [20_000.0, 40_000.0, 60_000.0, 80_000.0]);
        assert_eq!(nice_ticks(3.0, 3.0, 5).0, (2.0, 4.0));
        // Nothing a caller passes makes it loop or allocate without bound.
        assert_eq!(nice_ticks(f64::NEG_INFINITY, 1.0, 5), ((0.0, 1.0), vec![0.0, 1.0]));
        assert_eq!(nice_ticks(0.0, f64::NAN, 5), ((0.0, 1.0), vec![0.0, 1.0]));
        assert_eq!(nice_ticks(1e300, 1e300 * (1.0 + 1e-15), 5).1.len(), 2);
        assert_eq!(nice_ticks(-1e308, 1e308, 5), ((-1e308, 1e308), vec![-1e308, 1e308]));
    }

    #[test]
    fn tick_labels_carry_the_decimals_the_step_needs() {
        assert_eq!(tick_label(0.1 + 0.2, 0.1), "0.3");
        assert_eq!(tick_label(20_000.0, 20_000.0), "20000");
        assert_eq!(tick_label(-1e-17, 0.05), "0.00");
        assert_eq!(tick_label(2.5, 0.5), "2.5");
    }

    fn two_series(style: LineStyle) -> LineChart {
        LineChart {
            title: "success".into(),
            x_label: "updates".into(),
            y_label: "%".into(),
            x_range: Some([0.0, 100.0]),
            y_range: Some([0.0, 50.0]),
            series: vec![
                Series {
                    name: "a".into(),
                    x: vec![0.0, 50.0, 100.0],
                    y: vec![10.0, 20.0, 40.0],
                    color: [200, 0, 0],
                    style,
                },
                Series {
                    name: "bb".into(),
                    x: vec![25.0, 75.0],
                    y: vec![45.0, 5.0],
                    color: [0, 0, 200],
                    style: LineStyle::Points,
                },
            ],
        }
    }

    /// The plot area a chart like `two_series` is drawn in.
    fn frame_of(chart: &LineChart, size: (u32, u32)) -> Frame {
        let names: Vec<&str> = chart.series.iter().map(|s| s.name.as_str()).collect();
        let [x, y] = [chart.x_range.unwrap(), chart.y_range.unwrap()].map(|[a, b]| (a, b));
        axes(size, (&chart.title, &chart.x_label, &chart.y_label), (x, y), &names, (true, false)).1
    }

    #[test]
    fn every_point_is_marked_in_its_colour_where_the_axes_put_it() {
        for style in [LineStyle::Solid, LineStyle::Dashed, LineStyle::Points] {
            let chart = two_series(style);
            let img = render_lines(&chart, 640, 360).unwrap();
            let frame = frame_of(&chart, (640, 360));
            assert!(frame.left > 12 && frame.right < 640 - 16 - 28, "room for the labels and the legend");
            for s in &chart.series {
                for (&x, &y) in s.x.iter().zip(&s.y) {
                    assert_eq!(colour_at(&img, frame.px(x, y)), s.color, "{style:?} {} at ({x}, {y})", s.name);
                }
            }
            // Nothing of the first series far from its line: top-left of the plot area.
            assert_ne!(colour_at(&img, frame.px(2.0, 48.0)), [200, 0, 0]);
        }
    }

    #[test]
    fn a_dashed_line_has_gaps_and_a_solid_one_none() {
        let flat = |style| LineChart {
            series: vec![Series {
                name: "flat".into(),
                x: vec![0.0, 100.0],
                y: vec![20.0, 20.0],
                color: [0, 150, 0],
                style,
            }],
            ..two_series(LineStyle::Solid)
        };
        let inked = |style| {
            let chart = flat(style);
            let img = render_lines(&chart, 640, 360).unwrap();
            let frame = frame_of(&chart, (640, 360));
            let (x0, y) = frame.px(10.0, 20.0);
            let x1 = frame.px(90.0, 20.0).0;
            (x0..x1).filter(|&x| colour_at(&img, (x, y)) == [0, 150, 0]).count() as f64 / (x1 - x0) as f64
        };
        assert_eq!(inked(LineStyle::Solid), 1.0);
        let dashed = inked(LineStyle::Dashed);
        assert!((0.5..0.8).contains(&dashed), "{dashed}");
        assert_eq!(inked(LineStyle::Points), 0.0);
    }

    #[test]
    fn bars_rise_from_zero_to_their_values_with_error_bars() {
        let chart = BarChart {
            title: "coverage".into(),
            y_label: String::new(),
            groups: vec!["pink".into(), "white".into()],
            y_range: Some([0.0, 1.0]),
            series: vec![
                BarSeries { name: "state".into(), values: vec![0.8, 0.7], errors: vec![0.05, 0.0], color: [200, 0, 0] },
                BarSeries { name: "action".into(), values: vec![0.6, 0.95], errors: vec![], color: [0, 0, 200] },
            ],
        };
        let img = render_bars(&chart, 640, 360).unwrap();
        let names = ["state", "action"];
        let frame = axes((640, 360), ("coverage", "", ""), ((0.0, 2.0), (0.0, 1.0)), &names, (false, false)).1;
        // Group g spans [g, g + 1] on the x axis; its bars fill 0.1 to 0.9 of it, in series order.
        for (g, k, value) in [(0, 0, 0.8), (1, 0, 0.7), (0, 1, 0.6), (1, 1, 0.95)] {
            let colour = chart.series[k].color;
            let x = g as f64 + 0.1 + 0.4 * k as f64 + 0.1;
            assert_eq!(colour_at(&img, frame.px(x, 0.01)), colour, "bottom of {g}/{k}");
            assert_eq!(colour_at(&img, frame.px(x, value - 0.02)), colour, "top of {g}/{k}");
            assert_ne!(colour_at(&img, frame.px(x, value + 0.03)), colour, "above {g}/{k}");
        }
        // The first bar's error bar reaches 0.85, drawn in ink over the middle of the bar.
        let (mid, _) = frame.px(0.3, 0.0);
        let ink_rows =
            (0..360).filter(|&y| (mid - 1..=mid + 1).any(|x| colour_at(&img, (x, y)) == INK)).collect::<Vec<_>>();
        let top = frame.px(0.3, 0.85).1;
        assert!(ink_rows.contains(&top) && !ink_rows.contains(&(top - 3)), "error bar top at {top}: {ink_rows:?}");
    }

    #[test]
    fn bad_charts_are_refused_naming_the_series() {
        let mut c = two_series(LineStyle::Solid);
        c.series[1].y.push(1.0);
        let e = render_lines(&c, 640, 360).unwrap_err().to_string();
        assert!(e.contains("bb") && e.contains("2 x values and 3 y values"), "{e}");
        let mut c = two_series(LineStyle::Solid);
        c.series[0].y[1] = f64::NAN;
        let e = render_lines(&c, 640, 360).unwrap_err().to_string();
        assert!(e.contains("\"a\"") && e.contains("NaN"), "{e}");
        let c = LineChart { x_range: Some([1.0, 1.0]), ..two_series(LineStyle::Solid) };
        assert!(render_lines(&c, 640, 360).unwrap_err().to_string().contains("x_range"));
        let c = LineChart { x_range: None, series: vec![], ..two_series(LineStyle::Solid) };
        assert!(render_lines(&c, 640, 360).is_err());
        assert!(render_lines(&two_series(LineStyle::Solid), 200, 100).is_err());
        let bars = |values: Vec<f64>, errors: Vec<f64>| BarChart {
            title: "t".into(),
            y_label: String::new(),
            groups: vec!["g".into(), "h".into()],
            y_range: None,
            series: vec![BarSeries { name: "s1".into(), values, errors, color: [0, 0, 0] }],
        };
        assert!(render_bars(&bars(vec![1.0, 2.0], vec![0.1, 0.2]), 640, 360).is_ok());
        for (values, errors) in [
            (vec![1.0], vec![]),
            (vec![1.0, 2.0], vec![0.1]),
            (vec![1.0, f64::INFINITY], vec![]),
            (vec![1.0, 2.0], vec![0.1, -0.1]),
        ] {
            let e = render_bars(&bars(values.clone(), errors.clone()), 640, 360).unwrap_err().to_string();
            assert!(e.contains("s1"), "{values:?} {errors:?}: {e}");
        }
        let none = BarChart { groups: vec![], series: vec![], ..bars(vec![], vec![]) };
        assert!(render_bars(&none, 640, 360).is_err());
    }

    #[test]
    fn charts_are_the_same_bytes_every_time() {
        let chart = two_series(LineStyle::Dashed);
        assert_eq!(render_lines(&chart, 640, 360).unwrap(), render_lines(&chart, 640, 360).unwrap());
    }
}
