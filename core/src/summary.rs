//! `summary.json`: the final numbers of a layer, and of a run (its top layer's numbers with
//! one entry per layer).

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a strata summary: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
}

/// The final numbers of a run (top-level keys: its top layer) or of one layer.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    #[serde(default = "first_layer")]
    pub layer: usize,
    /// The layer's skill length T, in its own decisions.
    #[serde(default)]
    pub skill_length: usize,
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub final_log_q: f64,
    pub final_intrinsic_reward: f64,
    /// Base-environment steps the layer collected.
    pub env_steps: u64,
    pub sac_steps: u64,
    pub epochs: usize,
    pub epoch_seconds_median: f64,
    pub seed: u64,
    /// Mean pairwise distance of the final positions of the skill grid's rollouts
    /// (continuous, d <= 2).
    pub grid_final_mean_distance: Option<f64>,
    /// Minimum pairwise distance of the final positions of every discrete skill.
    pub skills_final_min_distance: Option<f64>,
    /// Mean distance from its start of every evaluation rollout's final point (of what
    /// coverage counts: the torso's x-y for Ant), for the skills and for the random policy.
    #[serde(default)]
    pub mean_final_distance: Option<f64>,
    #[serde(default)]
    pub random_mean_final_distance: Option<f64>,
    /// Coverage and mean final distance of the same skills acting with sampled actions
    /// rather than their mean.
    #[serde(default)]
    pub sampled_coverage: Option<usize>,
    #[serde(default)]
    pub sampled_mean_final_distance: Option<f64>,
    /// Mean pairwise distance of the final points of every evaluation rollout, skills and
    /// random policy (HandReach: how different the end poses of the 15 fingertip
    /// coordinates are).
    #[serde(default)]
    pub final_spread: Option<f64>,
    #[serde(default)]
    pub random_final_spread: Option<f64>,
    /// The same numbers for each part of `eval.also`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also: Vec<PartCoverage>,
    /// Every layer of the run, bottom first (only in the run's own summary).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub layers: Vec<LayerSummary>,
}

/// Coverage and travel of one further part (`eval.also`) in the final evaluation.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PartCoverage {
    pub part: String,
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub mean_final_distance: f64,
    pub random_mean_final_distance: f64,
}

fn first_layer() -> usize {
    1
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct LayerSummary {
    pub layer: usize,
    pub skill_length: usize,
    pub coverage: usize,
    pub random_coverage: usize,
    pub coverage_ratio: f64,
    pub final_log_q: f64,
    pub final_intrinsic_reward: f64,
    pub env_steps: u64,
    pub epochs: usize,
}

impl From<&Summary> for LayerSummary {
    fn from(s: &Summary) -> Self {
        Self {
            layer: s.layer,
            skill_length: s.skill_length,
            coverage: s.coverage,
            random_coverage: s.random_coverage,
            coverage_ratio: s.coverage_ratio,
            final_log_q: s.final_log_q,
            final_intrinsic_reward: s.final_intrinsic_reward,
            env_steps: s.env_steps,
            epochs: s.epochs,
        }
    }
}

impl Summary {
    pub fn read(path: &Path) -> Result<Self, SummaryError> {
        let text = std::fs::read_to_string(path).map_err(|source| SummaryError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text).map_err(|source| SummaryError::Json {
            path: path.to_path_buf(),
            source,
        })
    }

    /// A summary from the JSON text `summary.json` holds.
    pub fn from_json(text: &str) -> Result<Self, serde_json::Error> {
        serde_json::from_str(text)
    }

    /// Pretty JSON, as `summary.json` holds it.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }

    pub fn write(&self, path: &Path) -> Result<(), SummaryError> {
        let text = self.to_json().map_err(|source| SummaryError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        std::fs::write(path, text + "\n").map_err(|source| SummaryError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}
