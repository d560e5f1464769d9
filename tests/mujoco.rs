//! End-to-end tests of the MuJoCo environments through `strata train`: the real binary, the
//! MuJoCo library and the model files the build fetched from PyPI, small budgets, fixed seeds.

mod common;

use common::{deterministic_metrics, layer, ok, repo, stderr, stopped, strata};
use std::path::Path;
use std::process::Command;
use strata_core::RunDir;
use strata_core::run_dir::Figure;

#[test]
fn fetch_push_skills_reach_more_gripper_positions_than_a_random_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("push");
    #[rustfmt::skip]
    let args = [
        "train", "--config", "configs/fetch-push.toml", "--seed", "3", "--out", out.to_str().unwrap(), "--quiet",
        "--set", "train.epochs=10", "--set", "collect.steps_per_epoch=400", "--set", "discriminator.steps=64",
        "--set", "alpha.anneal_steps=800", "--set", "eval.rollouts=16", "--set", "eval.every=100",
    ];
    ok(&strata(&args));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(layer(&out).summary()).unwrap()).unwrap();
    let (coverage, random) = (
        summary["coverage"].as_u64().unwrap(),
        summary["random_coverage"].as_u64().unwrap(),
    );
    // 0.1 m cells of gripper positions, 16 rollouts of 50 steps each way.
    assert!(
        coverage >= 2 * random,
        "skills {coverage} cells, random policy {random}"
    );
    for figure in Figure::ALL {
        assert!(layer(&out).figure(figure).is_file(), "{figure:?}");
    }
    let config = std::fs::read_to_string(RunDir::new(&out).config()).unwrap();
    assert!(
        config.contains("obs = \"gripper_pos\""),
        "the resolved config keeps the filter:\n{config}"
    );
}

#[test]
fn bad_environments_filters_and_missing_models_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bad");
    let o = strata(&[
        "train",
        "--config",
        "configs/fetch-push.toml",
        "--set",
        "env.kind=fetch_pull",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    for known in [
        "fetch_push",
        "fetch_pick_and_place",
        "hand_reach",
        "ant",
        "half_cheetah",
        "nav",
    ] {
        assert!(
            stderr(&o).contains(known),
            "the error lists {known}: {}",
            stderr(&o)
        );
    }
    let o = strata(&[
        "train",
        "--config",
        "configs/fetch-push.toml",
        "--set",
        "discriminator.obs=xy",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("discriminator.obs")
            && stderr(&o).contains("fetch_push has no part \"xy\""),
        "{}",
        stderr(&o)
    );
    let o = strata(&[
        "train",
        "--config",
        "configs/ant.toml",
        "--set",
        "eval.part=obs[100:200]",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("eval.part"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "nothing is created for a bad config");

    // Models that are not where the build put them: an error that says how to get them.
    let empty = tmp.path().join("no-deps");
    std::fs::create_dir(&empty).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_strata"))
        .args([
            "train",
            "--config",
            "configs/fetch-push.toml",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("STRATA_DEPS_DIR", &empty)
        .current_dir(repo())
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(1),
        "an error exit, not a crash: {}",
        stderr(&o)
    );
    assert!(
        stderr(&o).contains("fetch/push.xml not found")
            && stderr(&o).contains("cargo build")
            && stderr(&o).contains("STRATA_DEPS_DIR"),
        "{}",
        stderr(&o)
    );
    assert!(
        !out.exists(),
        "no run directory for an environment that cannot load"
    );
}

#[test]
fn a_stopped_fetch_run_resumes_exactly() {
    // PickAndPlace: the fingers move, so a saved state ends inside MuJoCo's last substep.
    let tmp = tempfile::tempdir().unwrap();
    let run = |dir: &Path, extra: &[&str]| {
        #[rustfmt::skip]
        let mut args = vec![
            "train", "--config", "configs/fetch-push.toml", "--set", "env.kind=fetch_pick_and_place", "--out", dir.to_str().unwrap(), "--quiet",
            "--set", "train.epochs=4", "--set", "checkpoint.every=1", "--set", "collect.steps_per_epoch=200",
            "--set", "sac.steps=16", "--set", "discriminator.steps=8", "--set", "eval.rollouts=4",
        ];
        args.extend_from_slice(extra);
        let out = strata(&args);
        if extra.contains(&"--stop-after") {
            stopped(&out);
        } else {
            ok(&out);
        }
    };
    let (whole, stopped) = (tmp.path().join("whole"), tmp.path().join("stopped"));
    run(&whole, &[]);
    run(&stopped, &["--stop-after", "2"]);
    assert_eq!(
        deterministic_metrics(&stopped).len(),
        3,
        "header and 2 epochs"
    );
    ok(&strata(&[
        "train",
        "--resume",
        stopped.to_str().unwrap(),
        "--quiet",
    ]));
    assert_eq!(
        deterministic_metrics(&whole),
        deterministic_metrics(&stopped)
    );
}
