//! Maze layouts from ASCII: `#` wall, `.` free, `S` a free start cell.

use std::fmt;
use std::path::Path;

/// A layout that failed to parse, with where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayoutError {
    /// The layout's name or file.
    pub source_name: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// What is wrong there.
    pub reason: String,
}

impl fmt::Display for LayoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "layout {} line {}, column {}: {}", self.source_name, self.line, self.column, self.reason)
    }
}

impl std::error::Error for LayoutError {}

impl From<LayoutError> for minav_core::Error {
    fn from(e: LayoutError) -> Self {
        minav_core::Error::InvalidConfig { field: "layout", value: e.source_name.clone(), reason: e.to_string() }
    }
}

/// One open room with a few obstacles.
pub const SIMPLE: &str = "\
##########
#........#
#..#.....#
#........#
#.....##.#
#...S....#
#.#......#
#........#
#....#...#
##########
";

/// Four rooms joined by doors.
pub const STANDARD: &str = "\
###############
#.....#.......#
#.....#.......#
#.............#
#..S..#.......#
###.#####.#####
#.....#.......#
#.....#.......#
#.............#
#.....#.......#
###############
";

/// A maze with long chains of turns.
pub const COMPLEX: &str = "\
#################
#S....#.........#
#.###.#.#######.#
#.#...#.#.....#.#
#.#.###.#.###.#.#
#.#.....#...#...#
#.#########.#####
#.......#...#...#
#######.#.###.#.#
#.......#.....#.#
#.#############.#
#...............#
#################
";

/// The names of the built-in layouts.
pub const BUILTIN: [&str; 3] = ["simple", "standard", "complex"];

/// An occupancy grid: row 0 is the first line of the text (north), column 0 the first character.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    name: String,
    rows: usize,
    cols: usize,
    wall: Vec<bool>,
    start: Option<(usize, usize)>,
}

impl Layout {
    /// A built-in layout: `simple`, `standard` or `complex`.
    ///
    /// # Errors
    ///
    /// A [`LayoutError`] naming the unknown layout.
    pub fn builtin(name: &str) -> Result<Self, LayoutError> {
        let text = match name {
            "simple" => SIMPLE,
            "standard" => STANDARD,
            "complex" => COMPLEX,
            _ => {
                return Err(LayoutError {
                    source_name: name.into(),
                    line: 0,
                    column: 0,
                    reason: format!(
                        "no built-in layout of that name (built-in: {}); give a file path, or random:rooms:SEED or random:maze:SEED",
                        BUILTIN.join(", ")
                    ),
                });
            }
        };
        Self::parse(name, text)
    }

    /// A built-in name, a generated layout's name (`random:rooms:SEED`, `random:maze:SEED`,
    /// optionally `:ROWSxCOLS`; [`generate`](super::generate)), or else a layout file.
    ///
    /// # Errors
    ///
    /// A [`LayoutError`] if the file cannot be read or parsed, or a generated layout's name is
    /// malformed.
    pub fn builtin_or_file(name_or_path: &str) -> Result<Self, LayoutError> {
        if let Some(generated) = super::generate::named(name_or_path) {
            return generated;
        }
        if BUILTIN.contains(&name_or_path) {
            Self::builtin(name_or_path)
        } else {
            Self::from_file(Path::new(name_or_path))
        }
    }

    /// Reads a layout file.
    ///
    /// # Errors
    ///
    /// A [`LayoutError`] if the file cannot be read (line 0) or does not parse.
    pub fn from_file(path: &Path) -> Result<Self, LayoutError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| LayoutError {
            source_name: name.clone(),
            line: 0,
            column: 0,
            reason: format!("cannot read the file: {e}"),
        })?;
        Self::parse(&name, &text)
    }

    /// Parses ASCII rows of `#`, `.` and at most one `S`. Trailing blank lines and a final
    /// newline are ignored; every other line must have the same length; the free cells must be
    /// enclosed by walls (no free cell on the border).
    ///
    /// # Errors
    ///
    /// A [`LayoutError`] naming the line and column of the first problem.
    pub fn parse(name: &str, text: &str) -> Result<Self, LayoutError> {
        let err =
            |line: usize, column: usize, reason: String| LayoutError { source_name: name.into(), line, column, reason };
        let lines: Vec<&str> =
            text.trim_end_matches(['\n', '\r', ' ']).lines().map(|l| l.trim_end_matches('\r')).collect();
        if lines.is_empty() || lines.iter().all(|l| l.is_empty()) {
            return Err(err(1, 1, "the layout is empty".into()));
        }
        let cols = lines[0].chars().count();
        let rows = lines.len();
        let mut wall = Vec::with_capacity(rows * cols);
        let mut start = None;
        for (r, line) in lines.iter().enumerate() {
            let n = line.chars().count();
            if n != cols {
                return Err(err(
                    r + 1,
                    n.min(cols) + 1,
                    format!("ragged row: {n} characters, but the first row has {cols}"),
                ));
            }
            for (c, ch) in line.chars().enumerate() {
                match ch {
                    '#' => wall.push(true),
                    '.' => wall.push(false),
                    'S' => {
                        if start.is_some() {
                            return Err(err(r + 1, c + 1, "a second start cell `S`".into()));
                        }
                        start = Some((r, c));
                        wall.push(false);
                    }
                    other => {
                        return Err(err(
                            r + 1,
                            c + 1,
                            format!("unknown character {other:?} (use `#` wall, `.` free, `S` start)"),
                        ));
                    }
                }
            }
        }
        let layout = Self { name: name.into(), rows, cols, wall, start };
        let mut any_free = false;
        for r in 0..rows {
            for c in 0..cols {
                if !layout.is_wall(r, c) {
                    any_free = true;
                    if r == 0 || c == 0 || r + 1 == rows || c + 1 == cols {
                        return Err(err(r + 1, c + 1, "not enclosed: a free cell on the border".into()));
                    }
                }
            }
        }
        if !any_free {
            return Err(err(1, 1, "no free cell".into()));
        }
        Ok(layout)
    }

    /// The layout's name (built-in name or file path).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Rows (north to south).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Columns (west to east).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// True for a wall cell; everything outside the grid is wall.
    pub fn is_wall(&self, row: usize, col: usize) -> bool {
        row >= self.rows || col >= self.cols || self.wall[row * self.cols + col]
    }

    /// True for a wall cell at signed coordinates (outside the grid is wall).
    pub fn is_wall_i(&self, row: i64, col: i64) -> bool {
        row < 0 || col < 0 || self.is_wall(row as usize, col as usize)
    }

    /// The `S` cell, if any.
    pub fn start(&self) -> Option<(usize, usize)> {
        self.start
    }

    /// The layout as the text [`parse`](Self::parse) reads: `#` wall, `.` free, `S` the start.
    pub fn to_text(&self) -> String {
        let mut out = String::with_capacity(self.rows * (self.cols + 1));
        for r in 0..self.rows {
            for c in 0..self.cols {
                out.push(if self.start == Some((r, c)) {
                    'S'
                } else if self.is_wall(r, c) {
                    '#'
                } else {
                    '.'
                });
            }
            out.push('\n');
        }
        out
    }

    /// Every free cell, row-major.
    pub fn free_cells(&self) -> Vec<(usize, usize)> {
        (0..self.rows).flat_map(|r| (0..self.cols).map(move |c| (r, c))).filter(|&(r, c)| !self.is_wall(r, c)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse() {
        for name in BUILTIN {
            let l = Layout::builtin(name).unwrap();
            assert!(l.start().is_some(), "{name} has a start");
            assert!(l.free_cells().len() > 20, "{name}");
        }
        assert!(Layout::builtin("nope").unwrap_err().reason.contains("simple"));
    }

    #[test]
    fn bad_layouts_name_line_and_column() {
        let e = Layout::parse("t", "####\n#..#\n#.#\n####\n").unwrap_err();
        assert_eq!((e.line, e.column), (3, 4), "{e}");
        assert!(e.reason.contains("ragged"));
        let e = Layout::parse("t", "####\n#.x#\n####\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 3), "{e}");
        assert!(e.reason.contains("'x'"));
        let e = Layout::parse("t", "####\n#...\n####\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 4), "{e}");
        assert!(e.reason.contains("enclosed"));
        let e = Layout::parse("t", "###\n###\n").unwrap_err();
        assert!(e.reason.contains("no free cell"));
        let e = Layout::parse("t", "#####\n#S.S#\n#####\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 4));
        assert!(Layout::parse("t", "").is_err());
        assert!(e.to_string().contains("line 2, column 4"));
        // Windows line endings and trailing blank lines are fine.
        assert!(Layout::parse("t", "###\r\n#.#\r\n###\r\n\n\n").is_ok());
    }
}
