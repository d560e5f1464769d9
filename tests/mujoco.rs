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
    // The skills' frames are rendered through Debian's EGL and Mesa.
    common::needs_egl();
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
    // Each of the first 8 skills rendered: a strip of 6 frames, start to end; skills differ.
    let strips: Vec<Vec<u8>> = (0..8)
        .map(|i| {
            let path = layer(&out)
                .figures()
                .join(format!("skills/skill-{i:02}.png"));
            std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        })
        .collect();
    for strip in &strips {
        assert!(strip.starts_with(b"\x89PNG"));
        // IHDR: width and height, big-endian, at bytes 16..24.
        assert_eq!(
            strip[16..24],
            [0, 0, 5, 160, 0, 0, 0, 180],
            "6 frames of 240 x 180"
        );
    }
    assert!(strips.windows(2).any(|w| w[0] != w[1]), "the skills differ");
    // One skill's frames, as the dashboard's explorer shows them.
    let frames_dir = tmp.path().join("frames");
    #[rustfmt::skip]
    let rolled = strata(&[
        "eval", "rollout", out.to_str().unwrap(), "--z", "0.9,-0.4", "--frames", "4",
        "--frames-dir", frames_dir.to_str().unwrap(), "--json",
    ]);
    ok(&rolled);
    let rolled: serde_json::Value = serde_json::from_slice(&rolled.stdout).unwrap();
    let files: Vec<&str> = rolled["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert_eq!(files.len(), 4, "{rolled}");
    assert!(files[0].ends_with("frame-0000.png") && files[3].ends_with("frame-0050.png"));
    let (first, last) = (
        std::fs::read(files[0]).unwrap(),
        std::fs::read(files[3]).unwrap(),
    );
    assert!(
        first.starts_with(b"\x89PNG") && first != last,
        "the skill moves the arm"
    );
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
