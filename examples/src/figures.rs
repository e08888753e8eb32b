//! The figures of `docs/results.md`, drawn from the numbers in `docs/figures/figures.toml`
//! (the `figures` example writes them; a test checks the committed PNGs are what they draw).

use std::path::Path;

use anyhow::{Context, Result, bail};
use minav_core::RgbImage;
use minav_rl::plot::{BarChart, LineChart, render_bars, render_lines};
use serde::Deserialize;

/// Every figure's size, pixels.
pub const SIZE: (u32, u32) = (800, 420);

/// A figures file: line charts and bar charts, each with the PNG it is drawn into.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Figures {
    /// The line charts (and scatters).
    #[serde(default)]
    pub lines: Vec<Figure<LineChart>>,
    /// The bar charts.
    #[serde(default)]
    pub bars: Vec<Figure<BarChart>>,
}

/// One figure: its file name (a plain `.png` name), where its numbers come from, and the chart.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Figure<C> {
    /// The PNG's file name, beside the figures file.
    pub file: String,
    /// The section of `docs/results.md` the numbers are copied from.
    pub source: String,
    /// What is drawn.
    pub chart: C,
}

/// Reads a figures file.
///
/// # Errors
///
/// If it cannot be read or is not a figures file (the error names it).
pub fn load(path: &Path) -> Result<Figures> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("{}: not a figures file", path.display()))
}

/// Every figure, drawn: its file name and image, in the file's order (line charts first).
///
/// # Errors
///
/// A file name that is not a plain `.png` name or is used twice, or a chart the renderer
/// refuses (the error names the figure).
pub fn render(figures: &Figures) -> Result<Vec<(String, RgbImage)>> {
    let (w, h) = SIZE;
    let lines = figures.lines.iter().map(|f| (&f.file, render_lines(&f.chart, w, h)));
    let bars = figures.bars.iter().map(|f| (&f.file, render_bars(&f.chart, w, h)));
    let mut drawn: Vec<(String, RgbImage)> = Vec::new();
    for (file, image) in lines.chain(bars) {
        let plain = !file.is_empty() && file.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
        if !plain || !file.ends_with(".png") {
            bail!("figure {file:?}: the file must be a plain name ending in .png");
        }
        if drawn.iter().any(|(f, _)| f == file) {
            bail!("figure {file:?} appears twice");
        }
        drawn.push((file.clone(), image.with_context(|| format!("figure {file}"))?));
    }
    Ok(drawn)
}
