//! Per-epoch metrics: `metrics.csv` (one row per epoch) and TensorBoard scalars.
//! Everything but the `time_*` columns is a deterministic function of config and seed.

use crate::learner::EpochMetrics;
use crate::run::{RunError, io_err};
use crate::tensorboard::EventWriter;
use std::io::Write;
use std::path::{Path, PathBuf};

pub const COLUMNS: [&str; 21] = [
    "epoch",
    "env_steps",
    "sac_steps",
    "policy_version",
    "policy_lag",
    "disc_loss",
    "log_q",
    "intrinsic_reward",
    "alpha",
    "alpha_loss",
    "critic_loss",
    "actor_loss",
    "entropy",
    "q",
    "coverage",
    "time_collect_s",
    "time_disc_s",
    "time_reward_s",
    "time_sac_s",
    "time_eval_s",
    "time_epoch_s",
];

fn to_row(m: &EpochMetrics) -> String {
    let cov = m.coverage.map(|c| c.to_string()).unwrap_or_default();
    let fields = [
        m.epoch.to_string(),
        m.env_steps.to_string(),
        m.sac_steps.to_string(),
        m.policy_version.to_string(),
        m.policy_lag.to_string(),
        m.disc_loss.to_string(),
        m.log_q.to_string(),
        m.intrinsic_reward.to_string(),
        m.alpha.to_string(),
        m.alpha_loss.to_string(),
        m.critic_loss.to_string(),
        m.actor_loss.to_string(),
        m.entropy.to_string(),
        m.q.to_string(),
        cov,
        format!("{:.6}", m.time_collect),
        format!("{:.6}", m.time_disc),
        format!("{:.6}", m.time_reward),
        format!("{:.6}", m.time_sac),
        format!("{:.6}", m.time_eval),
        format!("{:.6}", m.time_epoch),
    ];
    fields.join(",")
}

/// An epoch's `metrics.csv` row as a JSON object (an empty field is null).
pub fn to_json(m: &EpochMetrics) -> serde_json::Value {
    let row = to_row(m);
    let fields = COLUMNS.iter().zip(row.split(',')).map(|(k, v)| {
        (
            k.to_string(),
            v.parse::<f64>()
                .map(serde_json::Value::from)
                .unwrap_or(serde_json::Value::Null),
        )
    });
    serde_json::Value::Object(fields.collect())
}

fn from_row(line: &str) -> Option<EpochMetrics> {
    let f: Vec<&str> = line.split(',').collect();
    if f.len() != COLUMNS.len() {
        return None;
    }
    let n = |i: usize| f[i].parse::<f64>().ok();
    Some(EpochMetrics {
        epoch: f[0].parse().ok()?,
        env_steps: f[1].parse().ok()?,
        sac_steps: f[2].parse().ok()?,
        policy_version: f[3].parse().ok()?,
        policy_lag: f[4].parse().ok()?,
        disc_loss: n(5)?,
        log_q: n(6)?,
        intrinsic_reward: n(7)?,
        alpha: n(8)?,
        alpha_loss: n(9)?,
        critic_loss: n(10)?,
        actor_loss: n(11)?,
        entropy: n(12)?,
        q: n(13)?,
        coverage: f[14].parse().ok(),
        time_collect: n(15)?,
        time_disc: n(16)?,
        time_reward: n(17)?,
        time_sac: n(18)?,
        time_eval: n(19)?,
        time_epoch: n(20)?,
    })
}

pub struct MetricsLog {
    csv: PathBuf,
    tensorboard: EventWriter,
    rows: Vec<EpochMetrics>,
}

impl MetricsLog {
    /// Start `metrics.csv` afresh, or read back an existing one when resuming.
    pub fn open(out: &Path, resume: bool) -> Result<Self, RunError> {
        let csv = out.join("metrics.csv");
        let rows = if resume && csv.exists() {
            std::fs::read_to_string(&csv)
                .map_err(io_err(&csv))?
                .lines()
                .skip(1)
                .filter_map(from_row)
                .collect()
        } else {
            Vec::new()
        };
        let tb_dir = out.join("tensorboard");
        let tensorboard = EventWriter::create(&tb_dir).map_err(io_err(&tb_dir))?;
        let log = Self {
            csv,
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
    pub fn truncate_after(&mut self, epoch: usize) -> Result<(), RunError> {
        self.rows.retain(|r| r.epoch <= epoch);
        self.rewrite()
    }

    fn rewrite(&self) -> Result<(), RunError> {
        let mut text = COLUMNS.join(",") + "\n";
        for r in &self.rows {
            text += &(to_row(r) + "\n");
        }
        std::fs::write(&self.csv, text).map_err(io_err(&self.csv))
    }

    pub fn append(&mut self, m: &EpochMetrics) -> Result<(), RunError> {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.csv)
            .map_err(io_err(&self.csv))?;
        writeln!(f, "{}", to_row(m)).map_err(io_err(&self.csv))?;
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
        let tb = self.csv.with_file_name("tensorboard");
        self.tensorboard
            .scalars(m.epoch as i64, &scalars)
            .map_err(io_err(&tb))?;
        self.rows.push(m.clone());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip() {
        let m = EpochMetrics {
            epoch: 3,
            env_steps: 3000,
            policy_lag: 2,
            log_q: -1.25,
            coverage: Some(17),
            time_epoch: 0.5,
            ..Default::default()
        };
        assert_eq!(from_row(&to_row(&m)).unwrap(), m);
        let none = EpochMetrics {
            coverage: None,
            ..m
        };
        assert_eq!(from_row(&to_row(&none)).unwrap().coverage, None);
    }
}
