//! The layer's metrics log: `metrics.csv` (one row per epoch, the format is
//! `strata_core::metrics`'s) and the same scalars as TensorBoard events, whose step is the
//! env steps so far (the epoch is a scalar of its own), with the layer's config as text and
//! its figures as images.

use crate::tensorboard::EventWriter;
use std::io::Write;
use std::path::{Path, PathBuf};
use strata_core::{EpochMetrics, LayerDir};

#[derive(Debug, thiserror::Error)]
#[error("{}: {source}", path.display())]
pub struct MetricsError {
    path: PathBuf,
    source: std::io::Error,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> MetricsError + '_ {
    move |source| MetricsError {
        path: path.to_path_buf(),
        source,
    }
}

pub struct MetricsLog {
    csv: PathBuf,
    tensorboard_dir: PathBuf,
    tensorboard: EventWriter,
    rows: Vec<EpochMetrics>,
}

impl MetricsLog {
    /// Start `metrics.csv` afresh, or read back an existing one when resuming.
    pub fn open(layer: &LayerDir, resume: bool) -> Result<Self, MetricsError> {
        let csv = layer.metrics();
        let rows = if resume && csv.exists() {
            std::fs::read_to_string(&csv)
                .map_err(io_err(&csv))?
                .lines()
                .skip(1)
                .filter_map(EpochMetrics::from_csv_row)
                .collect()
        } else {
            Vec::new()
        };
        let tb_dir = layer.tensorboard();
        let tensorboard = EventWriter::create(&tb_dir).map_err(io_err(&tb_dir))?;
        let log = Self {
            csv,
            tensorboard_dir: tb_dir,
            tensorboard,
            rows,
        };
        log.rewrite()?;
        Ok(log)
    }

    pub fn rows(&self) -> &[EpochMetrics] {
        &self.rows
    }

    /// Forget epochs after a checkpoint (they will be trained again).
    pub fn truncate_after(&mut self, epoch: usize) -> Result<(), MetricsError> {
        self.rows.retain(|r| r.epoch <= epoch);
        self.rewrite()
    }

    fn rewrite(&self) -> Result<(), MetricsError> {
        let mut text = EpochMetrics::csv_header() + "\n";
        for r in &self.rows {
            text += &(r.to_csv_row() + "\n");
        }
        std::fs::write(&self.csv, text).map_err(io_err(&self.csv))
    }

    pub fn append(&mut self, m: &EpochMetrics) -> Result<(), MetricsError> {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.csv)
            .map_err(io_err(&self.csv))?;
        writeln!(f, "{}", m.to_csv_row()).map_err(io_err(&self.csv))?;
        let mut scalars = vec![
            ("discriminator/loss", m.disc_loss),
            ("discriminator/log_q", m.log_q),
            ("reward/intrinsic", m.intrinsic_reward),
            ("sac/alpha", m.alpha),
            ("sac/alpha_loss", m.alpha_loss),
            ("sac/critic_loss", m.critic_loss),
            ("sac/actor_loss", m.actor_loss),
            ("sac/entropy", m.entropy),
            ("sac/q", m.q),
            ("progress/env_steps", m.env_steps as f64),
            ("progress/epoch", m.epoch as f64),
            ("progress/policy_lag", m.policy_lag as f64),
            ("time/collect_s", m.time_collect),
            ("time/discriminator_s", m.time_disc),
            ("time/reward_s", m.time_reward),
            ("time/sac_s", m.time_sac),
            ("time/eval_s", m.time_eval),
            ("time/epoch_s", m.time_epoch),
        ];
        if let Some(c) = m.coverage {
            scalars.push(("eval/coverage", c as f64));
        }
        for (tag, value) in [
            ("metra/dual_lambda", m.dual_lambda),
            ("metra/phi_distance", m.phi_distance),
            ("metra/density_nll", m.density_nll),
        ] {
            scalars.extend(value.map(|v| (tag, v)));
        }
        self.tensorboard
            .scalars(m.env_steps as i64, &scalars)
            .map_err(io_err(&self.tensorboard_dir))?;
        self.rows.push(m.clone());
        Ok(())
    }

    /// The layer's config, as TensorBoard text (at step 0).
    pub fn config(&mut self, toml: &str) -> Result<(), MetricsError> {
        self.tensorboard
            .text(0, "config", &format!("```toml\n{toml}\n```"))
            .map_err(io_err(&self.tensorboard_dir))
    }

    /// Every PNG in `figures` (the layer's figures, once drawn), as TensorBoard images at
    /// the last epoch's env steps.
    pub fn figures(&mut self, figures: &Path) -> Result<(), MetricsError> {
        let step = self.rows.last().map_or(0, |r| r.env_steps as i64);
        let entries = match std::fs::read_dir(figures) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            entries => entries.map_err(io_err(figures))?,
        };
        let mut pngs: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e == "png"))
            .collect();
        pngs.sort();
        for path in pngs {
            let bytes = std::fs::read(&path).map_err(io_err(&path))?;
            let tag = path
                .file_stem()
                .map_or_else(String::new, |s| format!("figures/{}", s.to_string_lossy()));
            self.tensorboard
                .png(step, &tag, &bytes)
                .map_err(io_err(&path))?;
        }
        Ok(())
    }
}
