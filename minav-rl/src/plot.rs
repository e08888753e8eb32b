//! PNG plots of the training curves in a run's `metrics.jsonl`: one image per metric, the
//! value against the step, with the axis ranges written on it in a small bitmap font.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use minav_core::{Error, Result, RgbImage};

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

    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), rgb: [u8; 3]) {
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
        for s in 0..=steps {
            let x = x0 + (x1 - x0) * s / steps;
            let y = y0 + (y1 - y0) * s / steps;
            self.set(x, y, rgb);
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
}
