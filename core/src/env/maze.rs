//! `maze`: a maze of 1x1 cells with walls on cell borders, and its layout format.
//!
//! A step moves by `delta * a` (`a in [-1, 1]^2`). A step that would cross a wall is
//! projected to the closest reachable point: the crossed coordinate is put back on
//! the agent's side of the wall (a hair away from it) and the move is re-checked, so
//! the agent slides along walls and stops in corners. The agent starts uniformly in
//! the start cell, at least 0.05 from its borders.
//!
//! # Layout format
//! A text grid in which cells sit at odd rows and columns; the characters between
//! them are walls:
//! ```text
//! # comment lines start with '#'
//! +-+-+
//! |S  |      'S' marks the start cell, ' ' or '.' a free cell
//! + +-+      '-' is a wall between vertically adjacent cells, ' ' an opening
//! |   |      '|' is a wall between horizontally adjacent cells, ' ' an opening
//! +-+-+      the outer border must be closed
//! ```
//! Row 0 of the text is the top of the maze; cell `(row r, column c)` of an `R`-row
//! maze covers `x in [c, c+1]`, `y in [R-1-r, R-r]`.

use super::EnvConfigError;
use crate::config::excerpt;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MazeConfig {
    /// A built-in layout (`square_bottleneck`, `u_maze`, `corridor`) or a path to a layout
    /// file. A file is read where the config is loaded from a file (`strata train`, `strata
    /// run start`: relative to the working directory, a regular file of at most 64 KiB) and
    /// travels inline, as `layout_text`: no coordinator or run process opens a path a
    /// config names.
    pub layout: String,
    /// The layout itself (the format below); `layout` is then only its name.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub layout_text: Option<String>,
    /// Largest step per coordinate.
    pub delta: f32,
}

impl Default for MazeConfig {
    fn default() -> Self {
        Self {
            layout: "square_bottleneck".into(),
            layout_text: None,
            delta: 0.1,
        }
    }
}

const BUILT_IN: [(&str, &str); 3] = [
    (
        "square_bottleneck",
        include_str!("../../layouts/square_bottleneck.txt"),
    ),
    ("u_maze", include_str!("../../layouts/u_maze.txt")),
    ("corridor", include_str!("../../layouts/corridor.txt")),
];

impl MazeConfig {
    pub fn validate(&self) -> Result<(), EnvConfigError> {
        if !(self.delta > 0.0 && self.delta < 1.0) {
            return Err(EnvConfigError::invalid(
                "env.delta",
                format!(
                    "must be in (0, 1) for a maze of unit cells, got {}",
                    self.delta
                ),
            ));
        }
        Ok(())
    }

    fn built_in(&self) -> Option<&'static str> {
        BUILT_IN
            .iter()
            .find(|(name, _)| *name == self.layout)
            .map(|(_, text)| *text)
    }

    /// The layout: built in, or given inline. Never read from a file here (see
    /// [`Self::inline_layout_file`]).
    pub fn load_layout(&self) -> Result<MazeLayout, EnvConfigError> {
        match (&self.layout_text, self.built_in()) {
            (Some(text), _) if text.len() > MAX_LAYOUT_BYTES as usize => {
                Err(EnvConfigError::invalid(
                    "env.layout_text",
                    format!("{} bytes, more than {MAX_LAYOUT_BYTES}", text.len()),
                ))
            }
            (Some(text), _) => MazeLayout::parse(&self.layout, text),
            (None, Some(text)) => MazeLayout::parse(&self.layout, text),
            (None, None) => Err(EnvConfigError::invalid(
                "env.layout",
                format!(
                    "`{}` is not a built-in layout ({}) and no env.layout_text is given; a layout \
                     file is read only where a config file is loaded (strata train, strata run \
                     start), never by a coordinator",
                    excerpt(&self.layout, 200),
                    BUILT_IN.map(|(name, _)| name).join(", ")
                ),
            )),
        }
    }

    /// Read a layout file that `layout` names (a regular file of at most 64 KiB, relative
    /// to the working directory) into `layout_text`, so that the config carries it.
    pub fn inline_layout_file(&mut self) -> Result<(), EnvConfigError> {
        if self.layout_text.is_some() || self.built_in().is_some() {
            return Ok(());
        }
        let text = crate::fs::read_regular_text(Path::new(&self.layout), MAX_LAYOUT_BYTES)
            .map_err(|source| EnvConfigError::LayoutIo {
                path: excerpt(&self.layout, 200),
                source,
            })?;
        self.layout_text = Some(text);
        Ok(())
    }
}

/// The longest layout, inline or in a file.
pub const MAX_LAYOUT_BYTES: u64 = 64 << 10;

/// A wall segment from `(x0, y0)` to `(x1, y1)`; every wall is axis-aligned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl Wall {
    pub fn vertical(&self) -> bool {
        self.x0 == self.x1
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct MazeLayout {
    pub rows: usize,
    pub cols: usize,
    /// Start cell as (row, column), row 0 at the top.
    pub start: (usize, usize),
    pub walls: Vec<Wall>,
}

impl MazeLayout {
    pub fn parse(source_name: &str, text: &str) -> Result<Self, EnvConfigError> {
        let lines: Vec<(usize, &[u8])> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .map(|(i, l)| (i + 1, l.trim_end().as_bytes()))
            .collect();
        let err = |line: usize, message: String| EnvConfigError::Layout {
            source_name: source_name.into(),
            line,
            message,
        };
        let first_line = lines.first().map(|(n, _)| *n).unwrap_or(1);
        if lines.len() < 3 || lines.len().is_multiple_of(2) {
            return Err(err(
                first_line,
                format!(
                    "expected an odd number (>= 3) of grid lines, found {}",
                    lines.len()
                ),
            ));
        }
        let width = lines[0].1.len();
        if width < 3 || width.is_multiple_of(2) {
            return Err(err(
                first_line,
                format!("grid lines must have odd width >= 3, found {width}"),
            ));
        }
        let (rows, cols) = ((lines.len() - 1) / 2, (width - 1) / 2);
        let at = |r: usize, c: usize| lines[r].1.get(c).copied().unwrap_or(b' ');
        let mut start = None;
        let mut walls = Vec::new();
        for (i, &(line_no, line)) in lines.iter().enumerate() {
            if line.len() > width {
                return Err(err(
                    line_no,
                    format!(
                        "line is {} wide, the first grid line is {width}",
                        line.len()
                    ),
                ));
            }
            for j in 0..width {
                let ch = at(i, j);
                match (i % 2, j % 2) {
                    (0, 0) => {}
                    (1, 1) => match ch {
                        b'S' if start.is_some() => {
                            return Err(err(line_no, "more than one start cell 'S'".into()));
                        }
                        b'S' => start = Some(((i - 1) / 2, (j - 1) / 2)),
                        b' ' | b'.' => {}
                        other => {
                            return Err(err(
                                line_no,
                                format!(
                                    "unexpected '{}' in a cell at column {}",
                                    other as char,
                                    j + 1
                                ),
                            ));
                        }
                    },
                    (0, 1) => {
                        // Border between cell rows i/2 - 1 and i/2, spanning column (j-1)/2.
                        let boundary = i == 0 || i == lines.len() - 1;
                        match ch {
                            b'-' => {
                                let (c, y) = (((j - 1) / 2) as f32, (rows - i / 2) as f32);
                                walls.push(Wall {
                                    x0: c,
                                    y0: y,
                                    x1: c + 1.0,
                                    y1: y,
                                });
                            }
                            b' ' if boundary => {
                                return Err(err(
                                    line_no,
                                    format!("the outer border is open at column {}", j + 1),
                                ));
                            }
                            b' ' => {}
                            other => {
                                return Err(err(
                                    line_no,
                                    format!(
                                        "expected '-' or ' ' at column {}, found '{}'",
                                        j + 1,
                                        other as char
                                    ),
                                ));
                            }
                        }
                    }
                    _ => {
                        // (1, 0): border between cell columns j/2 - 1 and j/2, spanning row (i-1)/2.
                        let boundary = j == 0 || j == width - 1;
                        match ch {
                            b'|' => {
                                let (x, r) = ((j / 2) as f32, (i - 1) / 2);
                                let top = (rows - r) as f32;
                                walls.push(Wall {
                                    x0: x,
                                    y0: top - 1.0,
                                    x1: x,
                                    y1: top,
                                });
                            }
                            b' ' if boundary => {
                                return Err(err(
                                    line_no,
                                    format!("the outer border is open at column {}", j + 1),
                                ));
                            }
                            b' ' => {}
                            other => {
                                return Err(err(
                                    line_no,
                                    format!(
                                        "expected '|' or ' ' at column {}, found '{}'",
                                        j + 1,
                                        other as char
                                    ),
                                ));
                            }
                        }
                    }
                }
            }
        }
        let start = start.ok_or_else(|| err(first_line, "no start cell 'S'".into()))?;
        Ok(Self {
            rows,
            cols,
            start,
            walls,
        })
    }

    /// The lower-left corner of the start cell.
    pub fn start_cell_origin(&self) -> [f32; 2] {
        [self.start.1 as f32, (self.rows - 1 - self.start.0) as f32]
    }

    /// The centre of the start cell.
    pub fn start_centre(&self) -> [f32; 2] {
        let o = self.start_cell_origin();
        [o[0] + 0.5, o[1] + 0.5]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_layouts_parse() {
        for (name, _) in BUILT_IN {
            let l = MazeConfig {
                layout: name.into(),
                ..Default::default()
            }
            .load_layout()
            .unwrap();
            assert!(!l.walls.is_empty(), "{name}");
        }
        let l = MazeConfig::default().load_layout().unwrap();
        assert_eq!((l.rows, l.cols, l.start), (4, 4, (0, 0)));
        // 16 border walls + 3 interior vertical walls of the divider.
        assert_eq!(l.walls.len(), 19);
        assert_eq!(l.start_centre(), [0.5, 3.5]);
    }

    #[test]
    fn bad_layouts_name_the_problem() {
        let open = "+-+ +\n|S  |\n+-+-+\n";
        let e = MazeLayout::parse("t", open).unwrap_err().to_string();
        assert!(e.contains("outer border is open"), "{e}");
        let no_start = "+-+\n| |\n+-+\n";
        assert!(
            MazeLayout::parse("t", no_start)
                .unwrap_err()
                .to_string()
                .contains("no start")
        );
        let junk = "+-+\n|x|\n+-+\n";
        assert!(
            MazeLayout::parse("t", junk)
                .unwrap_err()
                .to_string()
                .contains("unexpected 'x'")
        );
        let mut missing = MazeConfig {
            layout: "/nonexistent/maze.txt".into(),
            ..Default::default()
        };
        let e = missing.inline_layout_file().unwrap_err().to_string();
        assert!(e.contains("/nonexistent/maze.txt"), "{e}");
    }

    #[test]
    fn a_layout_file_is_read_only_when_inlined_and_only_if_regular_and_small() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("u.txt");
        std::fs::write(&file, BUILT_IN[1].1).unwrap();
        let mut c = MazeConfig {
            layout: file.display().to_string(),
            ..Default::default()
        };
        let e = c.load_layout().unwrap_err().to_string();
        assert!(e.contains("not a built-in layout"), "not read: {e}");
        c.inline_layout_file().unwrap();
        assert_eq!(c.layout_text.as_deref(), Some(BUILT_IN[1].1));
        assert_eq!(c.load_layout().unwrap().cols, 3);

        let big = dir.path().join("big.txt");
        std::fs::write(&big, "#".repeat(MAX_LAYOUT_BYTES as usize + 1)).unwrap();
        for path in [big.as_path(), Path::new("/dev/zero"), dir.path()] {
            let mut c = MazeConfig {
                layout: path.display().to_string(),
                ..Default::default()
            };
            assert!(c.inline_layout_file().is_err(), "{}", path.display());
        }
        let inline_too_big = MazeConfig {
            layout_text: Some("#".repeat(MAX_LAYOUT_BYTES as usize + 1)),
            ..Default::default()
        };
        assert!(inline_too_big.load_layout().is_err());
    }
}
