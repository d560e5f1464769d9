//! `maze`: a point in a maze of 1x1 cells with walls on cell borders.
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

use super::{EnvError, Environment, check_state};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

const START_MARGIN: f32 = 0.05;
/// How far from a wall a projected point is put, so it stays on the agent's side.
const WALL_GAP: f32 = 1e-4;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MazeConfig {
    /// A built-in layout (`square_bottleneck`, `u_maze`, `corridor`) or a path to a layout file.
    pub layout: String,
    /// Largest step per coordinate.
    pub delta: f32,
}

impl Default for MazeConfig {
    fn default() -> Self {
        Self {
            layout: "square_bottleneck".into(),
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
    pub fn validate(&self) -> Result<(), EnvError> {
        if !(self.delta > 0.0 && self.delta < 1.0) {
            return Err(EnvError::Config(format!(
                "env.delta must be in (0, 1) for a maze of unit cells, got {}",
                self.delta
            )));
        }
        Ok(())
    }

    pub fn load_layout(&self) -> Result<MazeLayout, EnvError> {
        match BUILT_IN.iter().find(|(name, _)| *name == self.layout) {
            Some((name, text)) => MazeLayout::parse(name, text),
            None => {
                let text =
                    std::fs::read_to_string(&self.layout).map_err(|source| EnvError::Io {
                        path: self.layout.clone(),
                        source,
                    })?;
                MazeLayout::parse(&self.layout, &text)
            }
        }
    }
}

/// A wall segment from `(x0, y0)` to `(x1, y1)`; every wall is axis-aligned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wall {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

impl Wall {
    fn vertical(&self) -> bool {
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
    pub fn parse(source_name: &str, text: &str) -> Result<Self, EnvError> {
        let lines: Vec<(usize, &[u8])> = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .map(|(i, l)| (i + 1, l.trim_end().as_bytes()))
            .collect();
        let err = |line: usize, message: String| EnvError::Layout {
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

    /// The first wall crossed by the segment `p -> q`, if any.
    fn first_crossing(&self, p: [f32; 2], q: [f32; 2]) -> Option<&Wall> {
        let mut best: Option<(f32, &Wall)> = None;
        for w in &self.walls {
            // Axis-aligned: solve for the fraction t of the move at which it reaches the wall's line.
            let (axis, line, lo, hi) = if w.vertical() {
                (0, w.x0, w.y0, w.y1)
            } else {
                (1, w.y0, w.x0, w.x1)
            };
            let (a0, a1) = (p[axis], q[axis]);
            if (a0 - line) * (a1 - line) > 0.0 || a0 == a1 {
                continue;
            }
            let t = (line - a0) / (a1 - a0);
            let other = p[1 - axis] + t * (q[1 - axis] - p[1 - axis]);
            if other >= lo && other <= hi && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, w));
            }
        }
        best.map(|(_, w)| w)
    }

    /// Where a move from `p` towards `q` ends: `q` if nothing is in the way, else the closest reachable point.
    pub fn project(&self, p: [f32; 2], mut q: [f32; 2]) -> [f32; 2] {
        // Each projection removes motion along one axis, so two rounds suffice; a few more guard corners.
        for _ in 0..4 {
            let Some(w) = self.first_crossing(p, q) else {
                return q;
            };
            let (axis, line) = if w.vertical() { (0, w.x0) } else { (1, w.y0) };
            q[axis] = if p[axis] < line {
                line - WALL_GAP
            } else {
                line + WALL_GAP
            };
        }
        p
    }
}

pub struct Maze {
    config: MazeConfig,
    layout: MazeLayout,
    pos: [f32; 2],
}

impl Maze {
    pub fn new(config: MazeConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let layout = config.load_layout()?;
        let pos = layout.start_centre();
        Ok(Self {
            config,
            layout,
            pos,
        })
    }
}

impl MazeLayout {
    fn start_cell_origin(&self) -> [f32; 2] {
        [self.start.1 as f32, (self.rows - 1 - self.start.0) as f32]
    }

    fn start_centre(&self) -> [f32; 2] {
        let o = self.start_cell_origin();
        [o[0] + 0.5, o[1] + 0.5]
    }
}

impl Environment for Maze {
    fn obs_dim(&self) -> usize {
        2
    }

    fn action_dim(&self) -> usize {
        2
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        let o = self.layout.start_cell_origin();
        self.pos = [
            o[0] + rng.uniform_in(START_MARGIN, 1.0 - START_MARGIN),
            o[1] + rng.uniform_in(START_MARGIN, 1.0 - START_MARGIN),
        ];
        self.pos.to_vec()
    }

    fn step(&mut self, action: &[f32]) -> Vec<f32> {
        let a =
            |i: usize| action.get(i).copied().unwrap_or(0.0).clamp(-1.0, 1.0) * self.config.delta;
        let target = [self.pos[0] + a(0), self.pos[1] + a(1)];
        self.pos = self.layout.project(self.pos, target);
        self.pos.to_vec()
    }

    fn observe(&self) -> Vec<f32> {
        self.pos.to_vec()
    }

    fn features(&self) -> Vec<f32> {
        self.pos.to_vec()
    }

    fn state(&self) -> Vec<f64> {
        self.pos.map(|p| p as f64).to_vec()
    }

    fn set_state(&mut self, state: &[f64]) -> Result<(), EnvError> {
        check_state(state, 2)?;
        self.pos = [state[0] as f32, state[1] as f32];
        Ok(())
    }

    fn bounds(&self) -> Option<Vec<(f32, f32)>> {
        Some(vec![
            (0.0, self.layout.cols as f32),
            (0.0, self.layout.rows as f32),
        ])
    }

    fn walls(&self) -> Vec<Wall> {
        self.layout.walls.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bottleneck() -> Maze {
        Maze::new(MazeConfig::default()).unwrap()
    }

    #[test]
    fn built_in_layouts_parse() {
        for (name, _) in BUILT_IN {
            let m = Maze::new(MazeConfig {
                layout: name.into(),
                ..Default::default()
            })
            .unwrap();
            assert!(!m.layout.walls.is_empty(), "{name}");
        }
        let l = bottleneck().layout.clone();
        assert_eq!((l.rows, l.cols, l.start), (4, 4, (0, 0)));
        // 16 border walls + 3 interior vertical walls of the divider.
        assert_eq!(l.walls.len(), 19);
    }

    #[test]
    fn start_is_in_the_start_cell_away_from_walls() {
        let mut m = bottleneck();
        let mut rng = Rng::new(1);
        for _ in 0..200 {
            let s = m.reset(&mut rng);
            // Start cell (0, 0) of a 4-row maze covers x in [0, 1], y in [3, 4].
            assert!(
                s[0] >= 0.05 && s[0] <= 0.95 && s[1] >= 3.05 && s[1] <= 3.95,
                "{s:?}"
            );
        }
    }

    #[test]
    fn a_step_into_a_wall_is_projected_onto_the_near_side() {
        let mut m = bottleneck();
        // Outer left wall at x = 0: moving left from x = 0.05 by 0.1 stops just inside.
        m.set_state(&[0.05, 3.5]).unwrap();
        let s = m.step(&[-1.0, 0.0]);
        assert!(
            (s[0] - WALL_GAP).abs() < 1e-6 && (s[1] - 3.5).abs() < 1e-6,
            "{s:?}"
        );
        // Diagonal into the divider at x = 2 (row 0 of the text, y in [3, 4]): x stops, y still moves.
        m.set_state(&[1.95, 3.5]).unwrap();
        let s = m.step(&[1.0, 1.0]);
        assert!(
            (s[0] - (2.0 - WALL_GAP)).abs() < 1e-5 && (s[1] - 3.6).abs() < 1e-5,
            "{s:?}"
        );
        // Into the top-left corner: both coordinates are projected.
        m.set_state(&[0.05, 3.95]).unwrap();
        let s = m.step(&[-1.0, 1.0]);
        assert!(
            (s[0] - WALL_GAP).abs() < 1e-6 && (s[1] - (4.0 - WALL_GAP)).abs() < 1e-5,
            "{s:?}"
        );
        // Through the bottleneck (row 1, y in [2, 3]) there is no wall.
        m.set_state(&[1.95, 2.5]).unwrap();
        let s = m.step(&[1.0, 0.0]);
        assert!((s[0] - 2.05).abs() < 1e-5, "{s:?}");
    }

    #[test]
    fn no_sequence_of_steps_leaves_the_maze_or_crosses_the_divider_outside_the_gap() {
        for delta in [0.1, 0.5, 0.9] {
            let mut m = Maze::new(MazeConfig {
                delta,
                ..Default::default()
            })
            .unwrap();
            let mut rng = Rng::new(5);
            m.reset(&mut rng);
            let mut prev = m.features();
            for _ in 0..20_000 {
                let a = [rng.uniform_in(-1.0, 1.0), rng.uniform_in(-1.0, 1.0)];
                let s = m.step(&a);
                assert!(
                    s[0] > 0.0 && s[0] < 4.0 && s[1] > 0.0 && s[1] < 4.0,
                    "{s:?}"
                );
                let crossed_divider = (prev[0] - 2.0) * (s[0] - 2.0) < 0.0;
                if crossed_divider {
                    let y_at = prev[1] + (s[1] - prev[1]) * (2.0 - prev[0]) / (s[0] - prev[0]);
                    assert!(
                        (2.0..=3.0).contains(&y_at),
                        "delta {delta}: crossed the divider at y = {y_at}"
                    );
                }
                prev = s;
            }
        }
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
        let missing = MazeConfig {
            layout: "/nonexistent/maze.txt".into(),
            ..Default::default()
        };
        assert!(
            missing
                .load_layout()
                .unwrap_err()
                .to_string()
                .contains("/nonexistent/maze.txt")
        );
    }
}
