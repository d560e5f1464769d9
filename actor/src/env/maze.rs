//! `maze`: a point in a maze of 1x1 cells with walls on cell borders (the layout format is
//! `strata_core::env::MazeLayout`'s).
//!
//! A step moves by `delta * a` (`a in [-1, 1]^2`). A step that would cross a wall is
//! projected to the closest reachable point: the crossed coordinate is put back on
//! the agent's side of the wall (a hair away from it) and the move is re-checked, so
//! the agent slides along walls and stops in corners. The agent starts uniformly in
//! the start cell, at least 0.05 from its borders.

use super::{EnvError, Environment, check_state};
use strata_core::Rng;
use strata_core::env::{MazeConfig, MazeLayout, Wall};

const START_MARGIN: f32 = 0.05;
/// How far from a wall a projected point is put, so it stays on the agent's side.
const WALL_GAP: f32 = 1e-4;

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

/// The first wall crossed by the segment `p -> q`, if any.
fn first_crossing(layout: &MazeLayout, p: [f32; 2], q: [f32; 2]) -> Option<&Wall> {
    let mut best: Option<(f32, &Wall)> = None;
    for w in &layout.walls {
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
fn project(layout: &MazeLayout, p: [f32; 2], mut q: [f32; 2]) -> [f32; 2] {
    // Each projection removes motion along one axis, so two rounds suffice; a few more guard corners.
    for _ in 0..4 {
        let Some(w) = first_crossing(layout, p, q) else {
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
        self.pos = project(&self.layout, self.pos, target);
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
}
