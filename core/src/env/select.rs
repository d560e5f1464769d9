//! Which numbers of a state a consumer sees: the discriminator's filter (`discriminator.obs`,
//! e.g. only the gripper position) and the part coverage counts cells of (`eval.part`). The
//! policy always sees the whole observation.

use super::{EnvConfig, EnvConfigError};
use serde::{Deserialize, Serialize};
use std::ops::Range;

/// A named slice of an environment's features (its named parts, observed or not).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Part {
    pub name: &'static str,
    pub dim: usize,
}

/// What a config asks to see: `"obs"` (the whole observation), `"obs[a:b]"` (its entries
/// `a..b`), or part names; one string or a list, concatenated in the order given.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PartSpec {
    One(String),
    Many(Vec<String>),
}

impl PartSpec {
    pub fn names(&self) -> &[String] {
        match self {
            PartSpec::One(s) => std::slice::from_ref(s),
            PartSpec::Many(v) => v,
        }
    }
}

impl From<&str> for PartSpec {
    fn from(s: &str) -> Self {
        PartSpec::One(s.into())
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Piece {
    Obs(Range<usize>),
    Features(Range<usize>),
}

/// Slices of the observation and of the named parts, concatenated.
#[derive(Clone, Debug, PartialEq)]
pub struct Selector {
    pieces: Vec<Piece>,
    dim: usize,
}

impl Selector {
    /// Resolves `spec` against `env`'s observation and parts; the error names `key`, the part
    /// that does not exist and the ones that do.
    pub fn new(key: &str, spec: &PartSpec, env: &EnvConfig) -> Result<Self, EnvConfigError> {
        let fail = |message: String| EnvConfigError::invalid(key, message);
        let obs_dim = env.obs_dim();
        let parts = env.parts();
        if spec.names().is_empty() {
            return Err(fail(
                "names nothing; use \"obs\" for the whole observation".into(),
            ));
        }
        let mut pieces = Vec::new();
        for name in spec.names() {
            let name = name.trim();
            let piece = if name == "obs" {
                Piece::Obs(0..obs_dim)
            } else if let Some(range) = name.strip_prefix("obs[").and_then(|r| r.strip_suffix(']'))
            {
                let bad = || {
                    fail(format!(
                        "{name:?} is not obs[a:b] with 0 <= a < b <= {obs_dim} (the {} observation has {obs_dim} entries)",
                        env.kind()
                    ))
                };
                let (a, b) = range.split_once(':').ok_or_else(bad)?;
                let a: usize = if a.trim().is_empty() {
                    0
                } else {
                    a.trim().parse().map_err(|_| bad())?
                };
                let b: usize = if b.trim().is_empty() {
                    obs_dim
                } else {
                    b.trim().parse().map_err(|_| bad())?
                };
                if a >= b || b > obs_dim {
                    return Err(bad());
                }
                Piece::Obs(a..b)
            } else {
                let mut start = 0;
                let mut found = None;
                for p in &parts {
                    if p.name == name {
                        found = Some(start..start + p.dim);
                    }
                    start += p.dim;
                }
                let known: Vec<&str> = parts.iter().map(|p| p.name).collect();
                Piece::Features(found.ok_or_else(|| {
                    fail(format!("{} has no part {name:?}; it has {}, or \"obs\" / \"obs[a:b]\" of its {obs_dim}-entry observation", env.kind(), known.join(", ")))
                })?)
            };
            pieces.push(piece);
        }
        let dim = pieces.iter().map(|p| match p {
            Piece::Obs(r) | Piece::Features(r) => r.len(),
        });
        Ok(Self {
            dim: dim.sum(),
            pieces,
        })
    }

    /// The environment's first part (what coverage counts by default).
    pub fn first_part(env: &EnvConfig) -> Self {
        let dim = env.parts().first().map_or(0, |p| p.dim);
        Self {
            pieces: vec![Piece::Features(0..dim)],
            dim,
        }
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn apply(&self, obs: &[f32], features: &[f32]) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.dim);
        for p in &self.pieces {
            match p {
                Piece::Obs(r) => out.extend_from_slice(&obs[r.clone()]),
                Piece::Features(r) => out.extend_from_slice(&features[r.clone()]),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{FetchConfig, NavConfig};

    fn select(spec: PartSpec, env: &EnvConfig) -> Result<Selector, EnvConfigError> {
        Selector::new("discriminator.obs", &spec, env)
    }

    #[test]
    fn parts_and_ranges_concatenate_in_the_order_given() {
        let push = EnvConfig::FetchPush(FetchConfig::default());
        let s = select(
            PartSpec::Many(vec![
                "object_pos".into(),
                "obs[3:5]".into(),
                "gripper_pos".into(),
            ]),
            &push,
        )
        .unwrap();
        assert_eq!(s.dim(), 8);
        let obs: Vec<f32> = (0..25).map(|i| i as f32).collect();
        let features: Vec<f32> = (100..109).map(|i| i as f32).collect();
        assert_eq!(
            s.apply(&obs, &features),
            vec![106.0, 107.0, 108.0, 3.0, 4.0, 103.0, 104.0, 105.0]
        );
        assert_eq!(
            select("obs".into(), &push).unwrap().apply(&obs, &features),
            obs
        );
        assert_eq!(select("obs[:2]".into(), &push).unwrap().dim(), 2);
        assert_eq!(
            Selector::first_part(&push).apply(&obs, &features),
            vec![100.0, 101.0, 102.0]
        );
    }

    #[test]
    fn unknown_parts_and_bad_ranges_are_named() {
        let push = EnvConfig::FetchPush(FetchConfig::default());
        let e = select("xy".into(), &push).unwrap_err().to_string();
        assert!(
            e.contains("discriminator.obs")
                && e.contains("fetch_push has no part \"xy\"")
                && e.contains("gripper_pos, object_pos"),
            "{e}"
        );
        let nav = EnvConfig::Nav(NavConfig::default());
        for bad in ["obs[2:1]", "obs[0:3]", "obs[a:b]", "obs[1]"] {
            let e = select(bad.into(), &nav).unwrap_err().to_string();
            assert!(
                e.contains("obs[a:b]") && e.contains("2 entries"),
                "{bad}: {e}"
            );
        }
        assert!(select(PartSpec::Many(vec![]), &nav).is_err());
    }
}
