//! The hierarchy on a local cluster: `strata up` on loopback schedules layer after layer,
//! freezes and registers each, and the next layer's actors download the frozen stack over
//! gRPC; a run can start from another run's frozen layers.

mod common;

use common::{Coordinator, run_dir, strata_run, strata_run_json as json};
use serde_json::Value;
use std::path::Path;
use std::time::{Duration, Instant};
use strata_core::run_dir::Figure;

/// `strata run ARGS`, which must fail; its stderr.
fn refused(url: &str, args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_strata"))
        .arg("run")
        .args(args)
        .args(["--coordinator", url])
        .current_dir(common::repo())
        .output()
        .unwrap();
    assert!(!out.status.success(), "strata run {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn finished(url: &str, id: i64) -> Value {
    let start = Instant::now();
    loop {
        let run = json(url, &["status", &id.to_string()]);
        if run["state"] != "RUNNING" {
            assert_eq!(run["state"], "SUCCEEDED", "{run}");
            return run;
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "run {id}: {run}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn text(url: &str, args: &[&str]) -> String {
    let out = strata_run(url, args);
    assert!(out.status.success(), "strata run {args:?}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

const BASE: &str = "seed = 3\ncheckpoint = { every = 1 }\n[env]\nkind = \"nav\"\nbox = 10.0\n";

fn layers(lengths: &[usize], env_steps: usize, epochs: usize) -> String {
    let mut t = BASE.to_string();
    for l in lengths {
        t += &format!(
            "[[layers]]\nskill_length = {l}\nepisode_length = {l}\nenv_steps_per_epoch = {env_steps}\nepochs = {epochs}\n"
        );
    }
    t
}

/// Check a finished run of `k` layers, which trained layers `first..=k` itself: per-layer
/// outputs, frozen registrations, events, and the top layer's actors acting through the
/// frozen stack they downloaded.
fn check_layers(url: &str, data: &Path, run: &Value, k: usize, first: usize) {
    let id = run["id"].as_i64().unwrap().to_string();
    assert_eq!(
        (run["layer"].as_u64(), run["layers"].as_u64()),
        (Some(k as u64), Some(k as u64)),
        "{run}"
    );
    let frozen = run["frozen"].as_array().unwrap();
    assert_eq!(
        frozen.len(),
        k,
        "every layer is frozen and registered: {run}"
    );
    assert_eq!(
        run["summary"]["layers"].as_array().map(|l| l.len()),
        Some(k),
        "{run}"
    );
    let dir = run_dir(data, run);
    for layer in 1..=k {
        let d = dir.layer(layer, k);
        let figures = [Figure::Skills, Figure::Coverage, Figure::Curves].map(|f| d.figure(f));
        for f in [d.metrics(), d.summary()].iter().chain(&figures) {
            assert!(f.exists(), "{}", f.display());
        }
        assert_eq!(
            frozen[layer - 1]["summary"]["layer"].as_u64(),
            Some(layer as u64)
        );
    }
    let events = text(url, &["watch", &id]);
    for layer in first..=k {
        assert!(
            layer == k || events.contains(&format!("layer {layer} of {k} finished")),
            "{events}"
        );
        assert!(
            events.contains(&format!("frozen layer {layer}: ")),
            "{events}"
        );
    }
    let logs = text(url, &["logs", &id, "--role", "actor"]);
    let below: Vec<String> = (1..k).map(|l| l.to_string()).collect();
    if k > 1 {
        let expected = format!("layer {k} acts through frozen layers ");
        assert!(
            logs.contains(&expected) && logs.contains("checksums verified"),
            "{logs}"
        );
        assert!(
            below
                .iter()
                .all(|l| logs.contains(&format!("{l} (version "))),
            "{logs}"
        );
    }
}

#[test]
fn the_coordinator_trains_layer_after_layer_and_runs_build_on_frozen_layers() {
    let tmp = tempfile::tempdir().unwrap();
    let up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    let url = up.url.as_str();
    let two = tmp.path().join("two.toml");
    std::fs::write(&two, layers(&[10, 10], 1000, 6)).unwrap();
    let three = tmp.path().join("three.toml");
    std::fs::write(&three, layers(&[5, 5, 5], 500, 3)).unwrap();

    let id2 = json(
        url,
        &[
            "start",
            two.to_str().unwrap(),
            "--name",
            "two",
            "--actors",
            "2",
            // In lockstep, so that its coverage does not depend on how quick each process is.
            "--set",
            "collect.lockstep_actors=2",
        ],
    )["id"]
        .as_i64()
        .unwrap();
    let run2 = finished(url, id2);
    check_layers(url, tmp.path(), &run2, 2, 1);
    // Each layer against random skills of its own at its own horizon (layer 2 against random
    // layer-1 skills for its 100 base steps), not layer 2 against layer 1: its 10x horizon
    // makes that nearly automatic. In lockstep seed 3 reaches 1.50 and 1.92 (the same in two
    // runs); with SAC's learning rate at 1e-12 0.07 and 0.21.
    let ratios: Vec<f64> = run2["summary"]["layers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["coverage_ratio"].as_f64().unwrap())
        .collect();
    assert!(
        ratios.iter().all(|&r| r >= common::LAYER_BAR),
        "each layer beats random skills at its horizon: {ratios:?}"
    );

    let id3 = json(
        url,
        &[
            "start",
            three.to_str().unwrap(),
            "--name",
            "three",
            "--actors",
            "2",
        ],
    )["id"]
        .as_i64()
        .unwrap();
    check_layers(url, tmp.path(), &finished(url, id3), 3, 1);

    // Layer 2 on top of run two's frozen layer 1, without retraining it.
    let id = json(
        url,
        &[
            "start",
            two.to_str().unwrap(),
            "--name",
            "on-top",
            "--from-run",
            &id2.to_string(),
            "--layers",
            "1",
        ],
    )["id"]
        .as_i64()
        .unwrap();
    let run = finished(url, id);
    check_layers(url, tmp.path(), &run, 2, 2);
    assert_eq!(
        run["summary"]["layers"][0], run2["summary"]["layers"][0],
        "layer 1 is run two's"
    );
    assert_eq!(run["frozen"][0]["checksum"], run2["frozen"][0]["checksum"]);
    let events = text(url, &["watch", &id.to_string()]);
    assert!(
        events.contains(&format!("layers 1-1 frozen from run {id2}")),
        "{events}"
    );

    // Bad input is refused before anything starts.
    let from = id2.to_string();
    let e = refused(
        url,
        &[
            "start",
            two.to_str().unwrap(),
            "--from-run",
            &from,
            "--layers",
            "3",
        ],
    );
    assert!(e.contains("has 2 frozen layers; 3 were asked for"), "{e}");
    let e = refused(
        url,
        &[
            "start",
            two.to_str().unwrap(),
            "--from-run",
            &from,
            "--layers",
            "2",
        ],
    );
    assert!(e.contains("none is left to train"), "{e}");
    let e = refused(
        url,
        &[
            "start",
            three.to_str().unwrap(),
            "--from-run",
            &from,
            "--layers",
            "1",
        ],
    );
    assert!(
        e.contains("skill_length 10") && e.contains("has 2, 5, true"),
        "{e}"
    );
    let frozen = run_dir(tmp.path(), &run2).frozen();
    let blob = frozen.path(&frozen.entries().unwrap()[0]);
    let mut bytes = std::fs::read(&blob).unwrap();
    bytes[100] ^= 1;
    std::fs::write(&blob, bytes).unwrap();
    let e = refused(
        url,
        &[
            "start",
            two.to_str().unwrap(),
            "--from-run",
            &from,
            "--layers",
            "1",
        ],
    );
    assert!(e.contains("checksum"), "{e}");
    let listed = json(url, &["list"]);
    assert_eq!(
        listed.as_array().map(|l| l.len()),
        Some(3),
        "refused runs were never created: {listed}"
    );
}
