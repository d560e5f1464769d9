//! The skill prior `p(z)`: continuous `U([-1, 1]^d)` (cDIAYN) or a uniform categorical
//! over `K` skills encoded one-hot (the DIAYN baseline).

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum SkillPrior {
    Continuous { dim: usize },
    Discrete { count: usize },
}

impl SkillPrior {
    /// Length of the skill vector the policy and discriminator see.
    pub fn input_dim(&self) -> usize {
        match *self {
            SkillPrior::Continuous { dim } => dim,
            SkillPrior::Discrete { count } => count,
        }
    }

    pub fn sample(&self, rng: &mut Rng) -> Vec<f32> {
        match *self {
            SkillPrior::Continuous { dim } => (0..dim).map(|_| rng.uniform_in(-1.0, 1.0)).collect(),
            SkillPrior::Discrete { count } => one_hot(rng.below(count), count),
        }
    }

    /// The skills shown in figures and used by the coverage metric: for d = 2 the 4x4
    /// grid of cell centres over `[-1, 1]^2` first, then random draws up to `n`; every
    /// skill in turn for a discrete prior.
    pub fn evaluation_set(&self, n: usize, rng: &mut Rng) -> Vec<Vec<f32>> {
        match *self {
            SkillPrior::Discrete { count } => (0..n).map(|i| one_hot(i % count, count)).collect(),
            SkillPrior::Continuous { .. } => {
                let mut set = self.grid();
                set.truncate(n);
                while set.len() < n {
                    set.push(self.sample(rng));
                }
                set
            }
        }
    }

    /// The 4x4 grid (d = 2) or 16 evenly spaced values (d = 1); empty otherwise.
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
            SkillPrior::Continuous { .. } => Vec::new(),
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
