//! The figures of `docs/results.md`, drawn from the numbers in `docs/figures/figures.toml`
//! (the `figures` example writes them; tests check the committed PNGs are what they draw and
//! that every number drawn is written in the page's sections each figure names, [`unsourced`]).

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
    /// The sections of `docs/results.md` the numbers are copied from: the start of each
    /// heading's text, separated by `;`, with any remark in parentheses
    /// ([`source_sections`]).
    pub source: String,
    /// What is drawn.
    pub chart: C,
}

/// Reads a figures file.
///
/// # Errors
///
/// If it cannot be read, is not a figures file, or has a table of one kind of figure under a
/// figure of the other (the error names the file and line).
pub fn load(path: &Path) -> Result<Figures> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    check_nesting(&text).with_context(|| format!("{}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("{}: not a figures file", path.display()))
}

/// TOML puts a `[[lines.chart.series]]` written after a `[[bars]]` figure into the last
/// `[[lines]]` figure, wherever that is in the file (and `[[bars.chart.series]]` after a
/// `[[lines]]` into the last bar chart), so such a file would draw without complaint into the
/// wrong figure. This refuses it: every `lines.*` table must follow a `[[lines]]` header with no
/// `[[bars]]` between them, and the same for `bars.*`.
fn check_nesting(text: &str) -> Result<()> {
    let mut figure: Option<&str> = None;
    for (n, line) in text.lines().enumerate() {
        let Some(header) = line.trim().strip_prefix('[') else { continue };
        let name = header.trim_start_matches('[').split(']').next().unwrap_or("").trim();
        if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c)) {
            continue; // not a table header (a nested array's line, say)
        }
        let (kind, rest) = name.split_once('.').unwrap_or((name, ""));
        if rest.is_empty() {
            figure = Some(kind);
        } else if figure != Some(kind) {
            let under = figure.map_or("no figure".to_string(), |f| format!("a [[{f}]] figure"));
            bail!(
                "line {}: {} under {under} would join the last [[{kind}]] figure; put it under its [[{kind}]]",
                n + 1,
                line.trim()
            );
        }
    }
    Ok(())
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

/// The sections a figure's `source` names, looked up in a Markdown page: the names are split
/// at `;` once any parenthesised remark is removed, and each must begin a heading's text
/// (`## Name (a remark)` matches `Name`). A section runs from its heading to the next
/// heading of any level; lines inside fenced code blocks are never headings.
///
/// # Errors
///
/// A name that begins no heading (the error quotes it).
pub fn source_sections<'a>(source: &str, markdown: &'a str) -> Result<Vec<&'a str>> {
    let mut depth = 0usize;
    let plain: String = source
        .chars()
        .filter(|&c| {
            let keep = depth == 0 && c != '(';
            match c {
                '(' => depth += 1,
                ')' => depth = depth.saturating_sub(1),
                _ => {}
            }
            keep && c != ')'
        })
        .collect();
    let headings = headings(markdown);
    plain
        .split(';')
        .map(str::trim)
        .filter(|name| !name.is_empty())
        .map(|name| {
            let at = headings
                .iter()
                .position(|&(_, text)| text.starts_with(name))
                .with_context(|| format!("source {name:?}: no heading of the page begins so"))?;
            let start = headings[at].0;
            let end = headings.get(at + 1).map_or(markdown.len(), |&(offset, _)| offset);
            Ok(&markdown[start..end])
        })
        .collect()
}

/// Every heading of a Markdown page outside fenced code: its byte offset and its text.
fn headings(markdown: &str) -> Vec<(usize, &str)> {
    let mut found = Vec::new();
    let mut fenced = false;
    let mut offset = 0;
    for line in markdown.split_inclusive('\n') {
        let text = line.trim_end();
        if text.starts_with("```") {
            fenced = !fenced;
        } else if !fenced && text.starts_with('#') {
            let title = text.trim_start_matches('#');
            if title.starts_with(' ') {
                found.push((offset, title.trim()));
            }
        }
        offset += line.len();
    }
    found
}

/// Every number written in a text: each run of digits, with at most one decimal point inside
/// it (`53.0/14.5%` holds 53.0 and 14.5; `3,088` holds 3 and 88).
pub fn numbers_in(text: &str) -> Vec<f64> {
    let mut found = Vec::new();
    let bytes = text.as_bytes();
    let mut i = 0;
    while i < bytes.len() {
        if !bytes[i].is_ascii_digit() {
            i += 1;
            continue;
        }
        let start = i;
        while i < bytes.len() && bytes[i].is_ascii_digit() {
            i += 1;
        }
        if i + 1 < bytes.len() && bytes[i] == b'.' && bytes[i + 1].is_ascii_digit() {
            i += 1;
            while i < bytes.len() && bytes[i].is_ascii_digit() {
                i += 1;
            }
        }
        found.extend(text[start..i].parse::<f64>().ok());
    }
    found
}

/// The numbers a figure draws that its source sections do not write: a line chart's `y` (and
/// its `x` where they are not whole, such as scores), a bar chart's values and errors, each
/// as `file: series: value`. Whole-number `x` (updates, hours) are left out, since the tables
/// write them as `15k` or in words.
///
/// # Errors
///
/// A source that names no section of the page.
pub fn unsourced(figures: &Figures, markdown: &str) -> Result<Vec<String>> {
    // The numbers each figure's source sections write, read once per figure.
    let written = |file: &str, source: &str| -> Result<Vec<f64>> {
        let sections = source_sections(source, markdown).with_context(|| format!("figure {file}"))?;
        Ok(sections.iter().flat_map(|s| numbers_in(s)).collect())
    };
    let mut missing = Vec::new();
    let mut check = |file: &str, written: &[f64], series: &str, drawn: &[f64]| {
        for &value in drawn {
            if !written.iter().any(|&w| (w - value).abs() <= 1e-9 * value.abs().max(1.0)) {
                missing.push(format!("{file}: {series}: {value}"));
            }
        }
    };
    for figure in &figures.lines {
        let numbers = written(&figure.file, &figure.source)?;
        for series in &figure.chart.series {
            check(&figure.file, &numbers, &series.name, &series.y);
            if series.x.iter().any(|x| x.fract() != 0.0) {
                check(&figure.file, &numbers, &series.name, &series.x);
            }
        }
    }
    for figure in &figures.bars {
        let numbers = written(&figure.file, &figure.source)?;
        for series in &figure.chart.series {
            check(&figure.file, &numbers, &series.name, &series.values);
            check(&figure.file, &numbers, &series.name, &series.errors);
        }
    }
    Ok(missing)
}
