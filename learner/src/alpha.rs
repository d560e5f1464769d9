//! Temperature schedules. `t` counts SAC gradient steps.
//! - fixed: `alpha = a0`
//! - linear: `alpha = a0 - min(t / t_anneal, 1) (a0 - a_T)`
//! - cyclical: linear with `t := t mod period`
//! - learned: SAC's automatic entropy tuning (the value lives in the SAC state)

use strata_core::config::{AlphaConfig, AlphaScheduleKind};

#[derive(Clone, Debug, PartialEq)]
pub enum AlphaSchedule {
    Fixed(f64),
    Linear {
        initial: f64,
        final_value: f64,
        anneal_steps: u64,
    },
    Cyclical {
        initial: f64,
        final_value: f64,
        anneal_steps: u64,
        period: u64,
    },
    Learned {
        initial: f64,
        target_entropy: f64,
    },
}

impl AlphaSchedule {
    pub fn from_config(c: &AlphaConfig, action_dim: usize) -> Self {
        let (initial, final_value, anneal_steps) = (c.initial, c.final_value, c.anneal_steps);
        match c.schedule {
            AlphaScheduleKind::Fixed => Self::Fixed(initial),
            AlphaScheduleKind::Linear => Self::Linear {
                initial,
                final_value,
                anneal_steps,
            },
            AlphaScheduleKind::Cyclical => Self::Cyclical {
                initial,
                final_value,
                anneal_steps,
                period: c.period,
            },
            AlphaScheduleKind::Learned => Self::Learned {
                initial,
                target_entropy: c.target_entropy.unwrap_or(-(action_dim as f64)),
            },
        }
    }

    /// The scheduled alpha at SAC step `t`; `None` when alpha is learned.
    pub fn at(&self, t: u64) -> Option<f64> {
        let linear =
            |t: u64, a0: f64, a_t: f64, n: u64| a0 - (t as f64 / n as f64).min(1.0) * (a0 - a_t);
        match *self {
            Self::Fixed(a) => Some(a),
            Self::Linear {
                initial,
                final_value,
                anneal_steps,
            } => Some(linear(t, initial, final_value, anneal_steps)),
            Self::Cyclical {
                initial,
                final_value,
                anneal_steps,
                period,
            } => Some(linear(t % period, initial, final_value, anneal_steps)),
            Self::Learned { .. } => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_at_chosen_steps() {
        let lin = AlphaSchedule::Linear {
            initial: 3.0,
            final_value: 0.1,
            anneal_steps: 4000,
        };
        assert_eq!(lin.at(0), Some(3.0));
        assert!((lin.at(1000).unwrap() - 2.275).abs() < 1e-12);
        assert!((lin.at(2000).unwrap() - 1.55).abs() < 1e-12);
        assert!((lin.at(4000).unwrap() - 0.1).abs() < 1e-12);
        assert!((lin.at(10_000).unwrap() - 0.1).abs() < 1e-12);
        let cyc = AlphaSchedule::Cyclical {
            initial: 3.0,
            final_value: 0.1,
            anneal_steps: 1000,
            period: 2000,
        };
        assert!((cyc.at(500).unwrap() - 1.55).abs() < 1e-12);
        assert!((cyc.at(1500).unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(cyc.at(2000), Some(3.0));
        assert!((cyc.at(2500).unwrap() - 1.55).abs() < 1e-12);
        assert_eq!(AlphaSchedule::Fixed(0.2).at(123_456), Some(0.2));
        let learned = AlphaSchedule::from_config(
            &AlphaConfig {
                schedule: AlphaScheduleKind::Learned,
                ..Default::default()
            },
            2,
        );
        assert_eq!(
            learned,
            AlphaSchedule::Learned {
                initial: 3.0,
                target_entropy: -2.0
            }
        );
        assert_eq!(learned.at(5), None);
    }
}
