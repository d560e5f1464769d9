//! The skill prior `p(z)`: continuous `U([-1, 1]^d)` (cDIAYN), uniform on the unit sphere
//! of `R^d` (METRA: its reward `(phi(s') - phi(s))^T z` needs unit-length `z`) or a uniform
//! categorical over `K` skills encoded one-hot (the DIAYN baseline).

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// One frozen skill's rollout as `strata eval rollout` prints it and the dashboard's skill
/// explorer draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkillPath {
    pub layer: usize,
    /// The skill as the policy got it (a sphere skill scaled to unit length).
    pub z: Vec<f32>,
    /// The start state.
    pub start: Vec<f64>,
    /// What each point of the path is (`eval.part`'s names).
    pub part: Vec<String>,
    /// The part at every base state, start included.
    pub path: Vec<Vec<f32>>,
    /// The box the environment keeps its first part in (per coordinate), if it has one.
    pub bounds: Option<Vec<(f32, f32)>>,
    /// Its walls, `[x0, y0, x1, y1]` each.
    pub walls: Vec<[f32; 4]>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SkillPrior {
    Continuous { dim: usize },
    Sphere { dim: usize },
    Discrete { count: usize },
}

impl SkillPrior {
    /// Length of the skill vector the policy and discriminator see.
    pub fn input_dim(&self) -> usize {
        match *self {
            SkillPrior::Continuous { dim } | SkillPrior::Sphere { dim } => dim,
            SkillPrior::Discrete { count } => count,
        }
    }

    /// Whether `z` lies in `[-1, 1]^d` and varies continuously (a layer above can act in it).
    pub fn is_continuous(&self) -> bool {
        !matches!(self, SkillPrior::Discrete { .. })
    }

    pub fn sample(&self, rng: &mut Rng) -> Vec<f32> {
        match *self {
            SkillPrior::Continuous { dim } => (0..dim).map(|_| rng.uniform_in(-1.0, 1.0)).collect(),
            // A standard normal vector's direction is uniform on the sphere.
            SkillPrior::Sphere { dim } => loop {
                let g: Vec<f32> = (0..dim).map(|_| rng.normal()).collect();
                if let Some(z) = unit(&g) {
                    break z;
                }
            },
            SkillPrior::Discrete { count } => one_hot(rng.below(count), count),
        }
    }

    /// The skill a layer above means by its action `a` in `[-1, 1]^d`: `a` itself, or for the
    /// sphere its direction (the first axis where `a = 0`).
    pub fn skill_of_action(&self, a: &[f32]) -> Vec<f32> {
        match self {
            SkillPrior::Sphere { .. } => unit(a).unwrap_or_else(|| one_hot(0, a.len())),
            _ => a.to_vec(),
        }
    }

    /// The skills shown in figures and used by the coverage metric: for d = 2 the 4x4
    /// grid of cell centres over `[-1, 1]^2` first, then random draws up to `n`; every
    /// skill in turn for a discrete prior.
    pub fn evaluation_set(&self, n: usize, rng: &mut Rng) -> Vec<Vec<f32>> {
        match *self {
            SkillPrior::Discrete { count } => (0..n).map(|i| one_hot(i % count, count)).collect(),
            SkillPrior::Continuous { .. } | SkillPrior::Sphere { .. } => {
                let mut set = self.grid();
                set.truncate(n);
                while set.len() < n {
                    set.push(self.sample(rng));
                }
                set
            }
        }
    }

    /// The 4x4 grid (d = 2) or 16 evenly spaced values (d = 1); on the sphere 16 evenly
    /// spaced directions (d = 2) or both (d = 1); empty otherwise.
    pub fn grid(&self) -> Vec<Vec<f32>> {
        let ticks = [-0.75f32, -0.25, 0.25, 0.75];
        match *self {
            SkillPrior::Continuous { dim: 1 } => (0..16)
                .map(|i| vec![-1.0 + (2 * i + 1) as f32 / 16.0])
                .collect(),
            SkillPrior::Continuous { dim: 2 } => ticks
                .iter()
                .flat_map(|&y| ticks.iter().map(move |&x| vec![x, y]))
                .collect(),
            SkillPrior::Sphere { dim: 1 } => vec![vec![-1.0], vec![1.0]],
            SkillPrior::Sphere { dim: 2 } => (0..16)
                .map(|i| {
                    let angle = std::f32::consts::TAU * i as f32 / 16.0;
                    vec![angle.cos(), angle.sin()]
                })
                .collect(),
            SkillPrior::Continuous { .. } | SkillPrior::Sphere { .. } => Vec::new(),
            SkillPrior::Discrete { count } => (0..count).map(|i| one_hot(i, count)).collect(),
        }
    }

    /// The index of a one-hot skill (discrete prior only).
    pub fn index_of(z: &[f32]) -> usize {
        z.iter()
            .enumerate()
            .fold(
                (0, f32::MIN),
                |best, (i, &v)| if v > best.1 { (i, v) } else { best },
            )
            .0
    }
}

/// `v / |v|`, or `None` for a vector too short to have a direction.
pub fn unit(v: &[f32]) -> Option<Vec<f32>> {
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    (norm > 1e-12 && norm.is_finite()).then(|| v.iter().map(|x| x / norm).collect())
}

fn one_hot(i: usize, n: usize) -> Vec<f32> {
    let mut v = vec![0.0; n];
    v[i] = 1.0;
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_lie_in_the_prior_support() {
        let mut rng = Rng::new(2);
        let c = SkillPrior::Continuous { dim: 3 };
        for _ in 0..1000 {
            assert!(c.sample(&mut rng).iter().all(|z| (-1.0..1.0).contains(z)));
        }
        let d = SkillPrior::Discrete { count: 8 };
        let z = d.sample(&mut rng);
        assert_eq!(z.iter().sum::<f32>(), 1.0);
        assert_eq!(z[SkillPrior::index_of(&z)], 1.0);
    }

    #[test]
    fn sphere_skills_have_unit_length_and_cover_every_direction() {
        let mut rng = Rng::new(4);
        let sphere = SkillPrior::Sphere { dim: 2 };
        let mut quadrants = [0usize; 4];
        for _ in 0..4000 {
            let z = sphere.sample(&mut rng);
            let norm = (z[0] * z[0] + z[1] * z[1]).sqrt();
            assert!((norm - 1.0).abs() < 1e-5, "{z:?}");
            quadrants[usize::from(z[0] > 0.0) * 2 + usize::from(z[1] > 0.0)] += 1;
        }
        // Uniform directions: about 1000 in each quadrant.
        assert!(
            quadrants.iter().all(|&q| (900..1100).contains(&q)),
            "{quadrants:?}"
        );
        let grid = sphere.grid();
        assert_eq!(grid.len(), 16);
        assert!((grid[4][0]).abs() < 1e-6 && (grid[4][1] - 1.0).abs() < 1e-6);
        // A layer above acting in [-1, 1]^2 means the direction of its action.
        assert_eq!(sphere.skill_of_action(&[0.3, 0.4]), vec![0.6, 0.8]);
        assert_eq!(sphere.skill_of_action(&[0.0, 0.0]), vec![1.0, 0.0]);
        let box_prior = SkillPrior::Continuous { dim: 2 };
        assert_eq!(box_prior.skill_of_action(&[0.3, 0.4]), vec![0.3, 0.4]);
    }

    #[test]
    fn evaluation_set_starts_with_the_grid() {
        let mut rng = Rng::new(2);
        let c = SkillPrior::Continuous { dim: 2 };
        let set = c.evaluation_set(64, &mut rng);
        assert_eq!(set.len(), 64);
        assert_eq!(set[0], vec![-0.75, -0.75]);
        assert_eq!(set[15], vec![0.75, 0.75]);
        let d = SkillPrior::Discrete { count: 8 }.evaluation_set(64, &mut rng);
        assert_eq!(SkillPrior::index_of(&d[9]), 1);
    }
}
