//! End-to-end tests of the skill hierarchy with `strata train`: real binary, small budgets,
//! fixed seeds.

mod common;

use common::{deterministic_metrics, ok, stopped, strata};
use std::path::Path;
use std::process::Output;
use strata_core::RunDir;
use strata_core::run_dir::Figure;

fn failure(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "strata should have failed:\nstdout: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(
        &std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .expect("JSON")
}

/// T = (10, 10) in a 20 x 20 box, 6 epochs of 500 environment steps per layer.
const TWO_LAYERS: &str = r#"
seed = 3
[env]
kind = "nav"
box = 10.0
[collect]
steps_per_epoch = 500
[[layers]]
skill_length = 10
episode_length = 10
epochs = 6
[[layers]]
skill_length = 10
episode_length = 10
epochs = 6
"#;

#[test]
fn two_layers_train_bottom_up_and_each_beats_random_skills_at_its_horizon() {
    let tmp = tempfile::tempdir().unwrap();
    let config = tmp.path().join("two.toml");
    std::fs::write(&config, TWO_LAYERS).unwrap();
    let run = tmp.path().join("run");
    ok(&strata(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--quiet",
    ]));

    let s = json(&RunDir::new(&run).summary());
    let layers = s["layers"].as_array().expect("layers");
    assert_eq!(layers.len(), 2, "{s}");
    let (c1, c2) = (
        layers[0]["coverage"].as_u64().unwrap(),
        layers[1]["coverage"].as_u64().unwrap(),
    );
    // Each layer against random skills of its own at its own horizon (layer 2's: random
    // layer-1 skills for the same 100 base steps), not layer 2 against layer 1, which its 10x
    // horizon makes nearly automatic. Seed 3 reaches 1.55 and 1.62; with SAC's learning rate
    // at 1e-12 0.07 and 0.21.
    for (k, layer) in layers.iter().enumerate() {
        let ratio = layer["coverage_ratio"].as_f64().unwrap();
        assert!(
            ratio >= common::LAYER_BAR,
            "layer {} covers {ratio:.2}x random: {s}",
            k + 1
        );
    }
    assert_eq!(
        (
            layers[0]["env_steps"].as_u64(),
            layers[1]["env_steps"].as_u64()
        ),
        (Some(3000), Some(3000)),
        "each layer collects 6 x 500 base steps"
    );
    assert_eq!(
        (s["layer"].as_u64(), s["coverage"].as_u64()),
        (Some(2), Some(c2)),
        "the top-level keys describe the top layer"
    );
    for k in 1..=2 {
        let dir = RunDir::new(&run).layer(k as usize, 2);
        assert_eq!(deterministic_metrics(dir.root()).len(), 7);
        assert!(dir.checkpoints().latest_file().exists() && dir.config().exists());
        for f in Figure::ALL {
            assert_eq!(
                &std::fs::read(dir.figure(f)).unwrap()[..4],
                b"\x89PNG",
                "layer {k} {f:?}"
            );
        }
        assert_eq!(json(&dir.summary())["layer"].as_u64(), Some(k));
    }
    let frozen = RunDir::new(&run).frozen().entries().unwrap();
    assert_eq!(frozen.len(), 2, "{frozen:?}");

    // Stopped in layer 1 and resumed, the run ends exactly as the uninterrupted one.
    let split = tmp.path().join("split");
    let o = strata(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        split.to_str().unwrap(),
        "--quiet",
        "--stop-after",
        "3",
    ]);
    stopped(&o);
    assert!(o.stdout.is_empty() && !RunDir::new(&split).layer(2, 2).root().exists());
    ok(&strata(&[
        "train",
        "--resume",
        split.to_str().unwrap(),
        "--quiet",
    ]));
    for k in 1..=2 {
        assert_eq!(
            deterministic_metrics(RunDir::new(&split).layer(k, 2).root()),
            deterministic_metrics(RunDir::new(&run).layer(k, 2).root()),
            "layer {k}"
        );
    }

    // One skill's path (`strata eval rollout`, what the dashboard's explorer draws): from
    // the same start, 10 base steps a layer-1 decision, 100 for layer 2; the same z draws
    // the same path, another z another one.
    let rollout = |layer: &str, z: &str| -> serde_json::Value {
        let out = ok(&strata(&[
            "eval",
            "rollout",
            run.to_str().unwrap(),
            "--layer",
            layer,
            "--z",
            z,
            "--json",
        ]));
        serde_json::from_str(&out).unwrap()
    };
    for (layer, steps) in [("1", 10), ("2", 100)] {
        let a = rollout(layer, "0.8,-0.6");
        let path = a["path"].as_array().unwrap();
        assert_eq!(path.len(), steps + 1, "layer {layer}: {a}");
        assert_eq!(path[0], a["start"], "the path starts at the start");
        assert_eq!(a["part"], serde_json::json!(["position"]));
        assert_eq!(rollout(layer, "0.8,-0.6"), a, "deterministic");
        let b = rollout(layer, "-0.8,0.6");
        assert_eq!(b["start"], a["start"]);
        assert_ne!(
            b["path"].as_array().unwrap().last(),
            path.last(),
            "layer {layer}"
        );
    }
    for (args, says) in [
        (vec!["--z", "0.5"], "z has 1 values"),
        (vec!["--z", "0.5,1.5"], "[-1, 1]"),
        (vec!["--z", "0.5,x"], "\"x\" is not a number"),
        (
            vec!["--z", "0.5,0.5", "--layer", "3"],
            "layer 3 does not exist",
        ),
        (
            vec!["--z", "0.5,0.5", "--start", "1"],
            "start state must be 2",
        ),
    ] {
        let mut all = vec!["eval", "rollout", run.to_str().unwrap()];
        all.extend(args.iter().copied());
        let e = failure(&strata(&all));
        assert!(e.contains(says), "{args:?}: {e}");
    }

    // Layer 1's skills held for layer 2's 100 base steps (`strata eval coverage`): the same
    // random baseline as layer 2's, and at layer 1's own length its summary's numbers.
    let held = |layer: &str, steps: &[&str]| -> serde_json::Value {
        let mut all = vec!["eval", "coverage", run.to_str().unwrap(), "--layer", layer];
        all.extend(steps);
        all.push("--json");
        serde_json::from_str(&ok(&strata(&all))).unwrap()
    };
    let long = held("1", &["--steps", "100"]);
    assert_eq!(
        (
            long["base_steps"].as_u64(),
            long["random_coverage"].as_u64()
        ),
        (Some(100), layers[1]["random_coverage"].as_u64()),
        "{long}"
    );
    let own = held("1", &[]);
    assert_eq!(
        (own["coverage"].as_u64(), own["base_steps"].as_u64()),
        (Some(c1), Some(10)),
        "{own}"
    );
    let e = failure(&strata(&[
        "eval",
        "coverage",
        run.to_str().unwrap(),
        "--steps",
        "15",
    ]));
    assert!(e.contains("10 base steps"), "{e}");

    // A frozen blob that fails its checksum is refused, never executed.
    let blob = RunDir::new(&run).frozen().path(&frozen[0]);
    let mut bytes = std::fs::read(&blob).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x20;
    std::fs::write(&blob, bytes).unwrap();
    let e = failure(&strata(&[
        "eval",
        "composability",
        run.to_str().unwrap(),
        "--layer",
        "2",
    ]));
    assert!(
        e.contains("frozen layer 1") && e.contains("checksum"),
        "{e}"
    );
}

#[test]
fn state_normalised_skills_compose_better_than_unnormalised_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let mut spread = Vec::new();
    for norm in [true, false] {
        let run = tmp.path().join(format!("norm-{norm}"));
        let norm_key = format!("skills.state_norm={norm}");
        ok(&strata(&[
            "train",
            "--config",
            "configs/nav2d.toml",
            "--set",
            "train.epochs=10",
            "--set",
            &norm_key,
            "--out",
            run.to_str().unwrap(),
            "--quiet",
        ]));
        let out = ok(&strata(&[
            "eval",
            "composability",
            run.to_str().unwrap(),
            "--json",
        ]));
        let report: serde_json::Value = serde_json::from_str(&out).expect("--json prints JSON");
        assert_eq!(report["skills"].as_array().map(|s| s.len()), Some(16));
        assert_eq!(report["starts"].as_array().map(|s| s.len()), Some(9));
        spread.push(report["spread"].as_f64().unwrap());
    }
    assert!(
        spread[0] < spread[1],
        "spread with state normalisation {} vs without {}",
        spread[0],
        spread[1]
    );

    // Start states from a file, far from the training start; a malformed one is named.
    let run = tmp.path().join("norm-true");
    let starts = tmp.path().join("starts.txt");
    std::fs::write(&starts, "0 0\n0.9 -0.9\n-0.9 0.9\n").unwrap();
    let out = ok(&strata(&[
        "eval",
        "composability",
        run.to_str().unwrap(),
        "--starts",
        starts.to_str().unwrap(),
        "--json",
    ]));
    assert_eq!(
        serde_json::from_str::<serde_json::Value>(&out).unwrap()["starts"]
            .as_array()
            .map(|s| s.len()),
        Some(3)
    );
    std::fs::write(&starts, "0 0\n0.5\n").unwrap();
    let e = failure(&strata(&[
        "eval",
        "composability",
        run.to_str().unwrap(),
        "--starts",
        starts.to_str().unwrap(),
    ]));
    assert!(e.contains("line 2: 1 numbers"), "{e}");
    let e = failure(&strata(&[
        "eval",
        "composability",
        run.to_str().unwrap(),
        "--layer",
        "2",
    ]));
    assert!(e.contains("layer 2 does not exist"), "{e}");
}

#[test]
fn impossible_hierarchies_are_refused_before_anything_starts() {
    let tmp = tempfile::tempdir().unwrap();
    for (text, expected) in [
        ("layers = []\n", "the list is empty"),
        (
            "[[layers]]\nskill_dim = 3\n[[layers]]\naction_dim = 2\n",
            "layer 2 (entry 2 of [[layers]]), `action_dim`: 2 does not match layer 1's skill_dim, 3",
        ),
        (
            "[[layers]]\naction_dim = 5\n",
            "does not match the environment's action dimension, 2",
        ),
        (
            "[[layers]]\nskill_length = 30\n[[layers]]\n",
            "`env_steps_per_epoch`: 1000 is not a multiple of 30",
        ),
    ] {
        let config = tmp.path().join("bad.toml");
        std::fs::write(&config, text).unwrap();
        let run = tmp.path().join("never");
        let e = failure(&strata(&[
            "train",
            "--config",
            config.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--quiet",
        ]));
        assert!(e.contains(expected), "{text}: {e}");
        assert!(!run.exists(), "nothing starts for {text}");
    }
}
