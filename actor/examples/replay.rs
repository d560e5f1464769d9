//! Replays recorded episodes of the Python originals (scripts/parity.sh writes them): each
//! starts from the recorded MuJoCo state, takes the recorded actions, and every observation
//! is compared with the recorded one. Prints one JSON line per episode with the largest
//! difference; exits 1 if any exceeds `--tolerance` (default 1e-4).
//!
//! ```text
//! cargo run --release -p strata-actor --example replay -- episodes.json [--tolerance 1e-4]
//! ```

use strata_actor::env;
use strata_core::{EnvConfig, Rng};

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
        for (a, expected) in e["actions"]
            .as_array()
            .ok_or("no actions")?
            .iter()
            .zip(e["obs"].as_array().ok_or("no obs")?.iter().skip(1))
        {
            let a: Vec<f32> = floats(a).into_iter().map(|x| x as f32).collect();
            diff = diff.max(max_diff(&env.step(&a), &floats(expected)));
        }
        worst = worst.max(diff);
        println!(
            "{}",
            serde_json::json!({ "env": kind, "steps": e["actions"].as_array().map_or(0, |a| a.len()), "max_abs_diff": diff, "reset_max_abs_diff": reset_diff })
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
