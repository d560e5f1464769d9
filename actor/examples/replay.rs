//! Replays recorded episodes of the Python originals (scripts/parity.sh writes them): each
//! starts from the recorded MuJoCo state, takes the recorded actions, and every observation
//! is compared with the recorded one, and every reward with what strata's task of that
//! environment pays (`strata_actor::task`: HalfCheetah-v5, Ant-v5, the Fetch tasks' sparse
//! reward for the recorded goal). Prints one JSON line per episode with the largest
//! differences; exits 1 if any exceeds `--tolerance` (default 1e-4).
//!
//! ```text
//! cargo run --release -p strata-actor --example replay -- episodes.json [--tolerance 1e-4]
//! ```

use strata_actor::task::{FETCH_THRESHOLD, ant_reward, half_cheetah_reward};
use strata_actor::{Environment, env};
use strata_core::{EnvConfig, Rng};

/// The reward strata's task of `config`'s environment pays for a step from `before` (the
/// features) to `env`'s state, or `None` where it has no task with gymnasium's reward.
fn task_reward(
    config: &EnvConfig,
    before: &[f32],
    env: &dyn Environment,
    action: &[f32],
    goal: Option<&[f64]>,
) -> Option<f64> {
    let after = env.features();
    match config {
        EnvConfig::HalfCheetah(_) => Some(half_cheetah_reward(before[0], after[0], action)),
        EnvConfig::Ant(a) if a.contact_forces => {
            Some(ant_reward(before[2], after[2], &env.observe(), action).0)
        }
        _ if config.fetch_task().is_some() => {
            let d = after[..3]
                .iter()
                .zip(goal?)
                .map(|(&a, &g)| (a as f64 - g).powi(2))
                .sum::<f64>()
                .sqrt();
            Some(-f64::from(u8::from(d > FETCH_THRESHOLD)))
        }
        _ => None,
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let path = args
        .first()
        .ok_or("usage: replay EPISODES.json [--tolerance T]")?;
    let tolerance: f64 = match args.iter().position(|a| a == "--tolerance") {
        Some(i) => args
            .get(i + 1)
            .ok_or("--tolerance needs a value")?
            .parse()?,
        None => 1e-4,
    };
    let episodes: Vec<serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(path)?)?;
    let mut worst = 0.0f64;
    for e in &episodes {
        let kind = e["env"].as_str().ok_or("episode without env")?;
        let env_config: EnvConfig = toml::from_str(&format!(
            "kind = \"{kind}\"\n{}",
            e["config"].as_str().unwrap_or("")
        ))?;
        let floats = |v: &serde_json::Value| -> Vec<f64> {
            v.as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default()
        };
        let mut env = env::build(&env_config)?;
        // The reset state (when the original's reset is deterministic) and the recorded state.
        let reset = env.reset(&mut Rng::new(0));
        let reset_diff = max_diff(&reset, &floats(&e["obs"][0]));
        let mut state = vec![0.0];
        state.extend(floats(&e["state"]));
        env.set_state(&state)?;
        let mut diff = max_diff(&env.observe(), &floats(&e["obs"][0]));
        let goal = floats(&e["goal"]);
        let goal = (!goal.is_empty()).then_some(goal.as_slice());
        let rewards = floats(&e["rewards"]);
        let mut reward_diff = None::<f64>;
        for (i, (a, expected)) in e["actions"]
            .as_array()
            .ok_or("no actions")?
            .iter()
            .zip(e["obs"].as_array().ok_or("no obs")?.iter().skip(1))
            .enumerate()
        {
            let a: Vec<f32> = floats(a).into_iter().map(|x| x as f32).collect();
            let before = env.features();
            diff = diff.max(max_diff(&env.step(&a), &floats(expected)));
            if let (Some(r), Some(&want)) = (
                task_reward(&env_config, &before, env.as_ref(), &a, goal),
                rewards.get(i),
            ) {
                reward_diff = Some(reward_diff.unwrap_or(0.0).max((r - want).abs()));
            }
        }
        worst = worst.max(reward_diff.unwrap_or(0.0));
        worst = worst.max(diff);
        println!(
            "{}",
            serde_json::json!({ "env": kind, "steps": e["actions"].as_array().map_or(0, |a| a.len()), "max_abs_diff": diff, "reset_max_abs_diff": reset_diff, "reward_max_abs_diff": reward_diff })
        );
    }
    if worst > tolerance {
        return Err(format!("largest difference {worst} exceeds {tolerance}").into());
    }
    Ok(())
}

fn max_diff(got: &[f32], expected: &[f64]) -> f64 {
    if got.len() != expected.len() {
        return f64::INFINITY;
    }
    got.iter()
        .zip(expected)
        .map(|(&g, &e)| (g as f64 - e).abs())
        .fold(0.0, f64::max)
}
