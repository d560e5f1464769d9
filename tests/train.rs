//! End-to-end tests of `strata train`: they run the real binary on small budgets with
//! fixed seeds, so every number they check is deterministic.

mod common;

use common::{deterministic_metrics, layer, ok, repo, stderr, stopped, strata, summary};
use std::path::Path;
use std::process::Command;
use strata_core::run_dir::Figure;
use strata_core::{RunDir, exit_code};

/// `strata train ARGS --out DIR/NAME --quiet`; with `--stop-after` it must stop, otherwise
/// finish.
fn train_into(dir: &Path, name: &str, args: &[&str]) -> std::path::PathBuf {
    let out = dir.join(name);
    let mut all = vec!["train"];
    all.extend_from_slice(args);
    all.extend(["--out", out.to_str().unwrap(), "--quiet"]);
    let o = strata(&all);
    if args.contains(&"--stop-after") {
        stopped(&o);
    } else {
        ok(&o);
    }
    out
}

const SMALL: [&str; 6] = [
    "--set",
    "collect.steps_per_epoch=200",
    "--set",
    "sac.steps=16",
    "--set",
    "discriminator.steps=8",
];

#[test]
fn default_config_learns_skills_that_cover_more_than_a_random_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("run");
    let o = strata(&[
        "train",
        "--config",
        "configs/nav2d.toml",
        "--seed",
        "1",
        "--set",
        "train.epochs=15",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    ok(&o);
    let s = summary(&out);
    let ratio = s["coverage_ratio"].as_f64().unwrap();
    // The full 50-epoch runs reach >= 2.5 (README); 15 epochs is 30% of the budget.
    assert!(ratio >= 1.8, "coverage ratio {ratio} after 15 epochs: {s}");
    assert!(
        s["grid_final_mean_distance"].as_f64().unwrap() >= 0.4,
        "{s}"
    );
    assert_eq!(s["env_steps"].as_u64(), Some(15_000));
    for f in Figure::ALL {
        let png = std::fs::read(layer(&out).figure(f)).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{f:?}");
    }
    assert_eq!(deterministic_metrics(&out).len(), 16);
    assert!(
        std::fs::read_dir(layer(&out).tensorboard())
            .unwrap()
            .count()
            >= 1
    );
    assert!(layer(&out).checkpoints().latest_file().exists());
    let config = std::fs::read_to_string(RunDir::new(&out).config()).unwrap();
    assert!(
        config.contains("[sac]") && config.contains("seed = 1"),
        "config.toml is fully resolved"
    );
}

#[test]
fn maze_skills_cover_more_than_a_random_policy() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("maze");
    ok(&strata(&[
        "train",
        "--config",
        "configs/maze-bottleneck.toml",
        "--set",
        "train.epochs=10",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]));
    let s = summary(&out);
    // 2.2 at 10 epochs, 2.7 at 50 (README).
    assert!(s["coverage_ratio"].as_f64().unwrap() >= 1.5, "{s}");
}

#[test]
fn discrete_diayn_learns_eight_skills_that_end_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("diayn");
    ok(&strata(&[
        "train",
        "--config",
        "configs/nav2d-diayn.toml",
        "--set",
        "train.epochs=12",
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]));
    let s = summary(&out);
    // Chance is log(1/8) = -2.08; this run reaches about -0.6 by epoch 12, and its closest
    // two end points are 0.41 apart (0.39-0.43 at 50 epochs over seeds 1-5, README).
    assert!(s["final_log_q"].as_f64().unwrap() > -1.0, "{s}");
    let min = s["skills_final_min_distance"].as_f64().unwrap();
    assert!(min >= 0.2, "two of the 8 skills end {min} apart: {s}");
    assert!(s["grid_final_mean_distance"].is_null(), "{s}");
}

#[test]
fn same_seed_gives_identical_metrics_and_resume_continues_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: &[&str]| {
        let mut args = vec![
            "--config",
            "configs/nav2d.toml",
            "--seed",
            "7",
            "--set",
            "train.epochs=6",
        ];
        args.extend_from_slice(&SMALL);
        args.extend_from_slice(extra);
        train_into(tmp.path(), name, &args)
    };
    let a = run("a", &[]);
    let b = run("b", &[]);
    assert_eq!(deterministic_metrics(&a), deterministic_metrics(&b));

    let c = run("c", &["--stop-after", "3"]);
    assert!(
        !layer(&c).summary().exists(),
        "a stopped run has no summary yet"
    );
    assert_eq!(deterministic_metrics(&c).len(), 4);
    ok(&strata(&[
        "train",
        "--resume",
        c.to_str().unwrap(),
        "--quiet",
    ]));
    // Weights, optimiser moments, replay, RNG streams and the actor's episode state are all
    // restored, so the resumed run is bit-identical, not merely close.
    assert_eq!(deterministic_metrics(&a), deterministic_metrics(&c));
    assert_eq!(summary(&a)["coverage"], summary(&c)["coverage"]);
}

#[test]
fn a_killed_run_resumes_from_its_last_checkpoint_and_ends_as_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let args = |dir: &Path| -> Vec<String> {
        let mut a: Vec<String> = [
            "train",
            "--config",
            "configs/nav2d.toml",
            "--seed",
            "3",
            "--set",
            "train.epochs=40",
            "--set",
            "checkpoint.every=1",
            "--quiet",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.push(dir.to_str().unwrap().to_string());
        a.extend(SMALL.iter().map(|s| s.to_string()));
        a
    };
    let whole = tmp.path().join("whole");
    ok(&strata(
        &args(&whole).iter().map(String::as_str).collect::<Vec<_>>(),
    ));

    let killed = tmp.path().join("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_strata"))
        .args(args(&killed))
        .current_dir(repo())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let latest = layer(&killed).checkpoints().latest_file();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while !std::fs::read_to_string(&latest).is_ok_and(|l| l.trim() >= "epoch-000003") {
        assert!(
            std::time::Instant::now() < deadline,
            "no checkpoint appeared"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: no chance to clean up
    child.wait().unwrap();
    ok(&strata(&[
        "train",
        "--resume",
        killed.to_str().unwrap(),
        "--quiet",
    ]));
    assert_eq!(
        deterministic_metrics(&whole),
        deterministic_metrics(&killed)
    );
}

#[test]
fn bad_input_is_refused_with_a_clear_error_and_nothing_is_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("bad");
    let o = strata(&[
        "train",
        "--config",
        "configs/nav2d.toml",
        "--set",
        "sac.learning_rate=1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(exit_code::FAILED));
    assert!(stderr(&o).contains("learning_rate"), "{}", stderr(&o));
    assert!(!out.exists(), "nothing is created for a bad config");
    // A usage error is clap's, with its own exit code; --help names the choices, the
    // environment variables and the exit codes.
    let o = strata(&["train", "--quiet"]);
    assert_eq!(o.status.code(), Some(exit_code::USAGE), "{}", stderr(&o));
    assert!(stderr(&o).contains("--config"), "{}", stderr(&o));
    let help = String::from_utf8(strata(&["--help"]).stdout).unwrap();
    for wanted in [
        "STRATA_LOG",
        "STRATA_DEPS_DIR",
        "STRATA_COORDINATOR",
        "3  stopped",
    ] {
        assert!(help.contains(wanted), "no {wanted} in\n{help}");
    }
    let help = String::from_utf8(strata(&["run", "list", "--help"]).stdout).unwrap();
    for wanted in [
        "[env: STRATA_COORDINATOR",
        "possible values: pending, running",
    ] {
        assert!(help.contains(wanted), "no {wanted} in\n{help}");
    }
    for (set, key) in [
        ("env.delta=0", "env.delta"),
        ("skills.length=0", "skills.length"),
        ("reward.prior_samples=0", "reward.prior_samples"),
        ("sac.batch_size=5000", "sac.batch_size"),
        ("skills.dim=0", "skills.dim"),
    ] {
        let o = strata(&[
            "train",
            "--config",
            "configs/nav2d.toml",
            "--set",
            set,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(
            !o.status.success() && stderr(&o).contains(key),
            "{set}: {}",
            stderr(&o)
        );
    }

    // A good run that stops after epoch 2 leaves a checkpoint.
    let run = tmp.path().join("run");
    let mut args = vec![
        "train",
        "--config",
        "configs/nav2d.toml",
        "--set",
        "train.epochs=5",
        "--set",
        "checkpoint.every=1",
        "--stop-after",
        "2",
        "--out",
        run.to_str().unwrap(),
        "--quiet",
    ];
    args.extend_from_slice(&SMALL);
    stopped(&strata(&args));
    // The same --out again is refused.
    let o = strata(&[
        "train",
        "--config",
        "configs/nav2d.toml",
        "--out",
        run.to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("--resume"),
        "{}",
        stderr(&o)
    );

    // An absurd learning rate makes the next epoch's losses non-finite: the run stops with
    // an error naming the epoch and the epoch-2 checkpoint stays the latest, loadable.
    let cfg = RunDir::new(&run).config();
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("lr = 0.0003", "lr = 1e30");
    std::fs::write(&cfg, text).unwrap();
    let o = strata(&["train", "--resume", run.to_str().unwrap(), "--quiet"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("at epoch 3"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(layer(&run).checkpoints().latest_file()).unwrap(),
        "epoch-000002"
    );

    // A corrupt checkpoint is named in the error.
    std::fs::write(
        layer(&run).checkpoints().epoch(2).tensors(),
        b"not safetensors",
    )
    .unwrap();
    let o = strata(&["train", "--resume", run.to_str().unwrap(), "--quiet"]);
    assert!(
        !o.status.success() && stderr(&o).contains("tensors.safetensors"),
        "{}",
        stderr(&o)
    );
}

/// The column of `metrics.csv` named `name`, row by row.
fn column(dir: &Path, name: &str) -> Vec<String> {
    let text = std::fs::read_to_string(layer(dir).metrics()).expect("metrics.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let i = header.iter().position(|h| *h == name).expect("the column");
    lines
        .map(|l| l.split(',').nth(i).unwrap_or("").to_string())
        .collect()
}

/// `configs/nav2d-metra.toml` with `sets` as `--set` values and `extra` arguments, trained
/// into `dir/name`.
fn nav2d_metra(dir: &Path, name: &str, sets: &[&str], extra: &[&str]) -> std::path::PathBuf {
    let mut args = vec!["--config", "configs/nav2d-metra.toml"];
    for set in sets {
        args.extend(["--set", set]);
    }
    args.extend_from_slice(extra);
    train_into(dir, name, &args)
}

/// The same run stopped after 3 epochs and resumed ends with `a`'s metrics.
fn assert_resumes_exactly(dir: &Path, a: &Path, sets: &[&str]) {
    let c = nav2d_metra(dir, "c", sets, &["--stop-after", "3"]);
    ok(&strata(&[
        "train",
        "--resume",
        c.to_str().unwrap(),
        "--quiet",
    ]));
    assert_eq!(deterministic_metrics(a), deterministic_metrics(&c));
}

#[test]
fn metra_on_2dnav_beats_the_random_policy_keeps_its_constraint_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let sets = ["train.epochs=15"];
    let a = nav2d_metra(tmp.path(), "a", &sets, &[]);
    let s = summary(&a);
    let ratio = s["coverage_ratio"].as_f64().unwrap();
    assert!(ratio >= 2.0, "coverage ratio {ratio}: {s}");
    // 2.76 at 15 epochs, 3.03 at 50 (README). The dual keeps phi's step at 1 or below (a little above while lambda catches up).
    let distance: Vec<f64> = column(&a, "phi_distance")
        .iter()
        .map(|v| v.parse().expect("METRA writes phi_distance every epoch"))
        .collect();
    let last = distance[distance.len() - 1];
    assert!(
        last <= 1.05 && last > 0.5,
        "mean |phi(s') - phi(s)| {distance:?}"
    );
    assert!(
        column(&a, "dual_lambda")
            .iter()
            .all(|v| v.parse::<f64>().is_ok())
    );
    // Zero-shot goals: z = the direction of phi(g) - phi(s0). The skills run the whole T
    // steps, so they pass their goal (0.65 m off against 1.24 for random z at 15 epochs).
    let o = strata(&[
        "eval",
        "goals",
        a.to_str().unwrap(),
        "--sample",
        "32",
        "--json",
    ]);
    ok(&o);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let distance = |who: &str| r[who]["mean_final_distance"].as_f64().unwrap();
    assert!(distance("discriminator") < 0.75 * distance("random"), "{r}");
    assert_reaiming_stops_at_the_goals(&a, &r);
    assert_aimed_skills_do_a_goal_task_untrained(tmp.path(), &a);
    assert_resumes_exactly(tmp.path(), &a, &sets);
}

/// `strata eval task`: a goal task's episodes with the skill named for the goal at every
/// decision of 4 steps and no task training reach many goals (of 32 at 15 epochs: 0.81 on
/// the machine that set the bar, 0.56 on another with the same code and seed), random skills
/// few (0.12; 0.03), and the same controller deciding once per 20-step skill fewer (0.38;
/// 0.28: its skills pass the goal), and the best of 64 held skills at least as many as that.
fn assert_aimed_skills_do_a_goal_task_untrained(dir: &Path, run: &Path) {
    let task = dir.join("nav-goals.toml");
    std::fs::write(
        &task,
        "[env]\nkind = \"nav\"\ndim = 2\ndelta = 0.1\nbox = 1.0\n\
         [task]\nkind = \"goal\"\ngoal_low = [-0.8, -0.8]\ngoal_high = [0.8, 0.8]\n\
         radius = 0.2\nepisode_length = 20\nskill_length = 4\n\
         [train]\neval_episodes = 32\n",
    )
    .unwrap();
    let eval = |sets: &[&str]| {
        let mut args = vec![
            "eval",
            "task",
            "--config",
            task.to_str().unwrap(),
            "--skills",
            run.to_str().unwrap(),
            "--oracle",
            "--json",
        ];
        for set in sets {
            args.extend(["--set", set]);
        }
        let o = strata(&args);
        ok(&o);
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
    };
    let r = eval(&[]);
    let success = |r: &serde_json::Value, who: &str| r[who]["success_rate"].as_f64().unwrap();
    assert_eq!(r["decision_steps"].as_u64(), Some(4), "{r}");
    let (aimed, random) = (success(&r, "aimed"), success(&r, "random"));
    assert!(aimed >= 0.45 && aimed >= 3.0 * random, "{r}");
    let held = eval(&["task.skill_length=20"]);
    assert!(success(&held, "aimed") < aimed - 0.2, "{held} against {r}");
    // The best of 64 skills held for the episode, each tried from its start, does at least as
    // well as the one skill aimed once.
    assert!(
        success(&held, "oracle") >= success(&held, "aimed"),
        "{held}"
    );
}

/// Re-aimed every 4 of the 20 steps (z named again from where the skill got to), the same
/// skills stop at goals that one z held for 20 steps passes: a new z at every re-aim, ends
/// nearer the goals, and goals reached that the single z misses.
fn assert_reaiming_stops_at_the_goals(run: &Path, single: &serde_json::Value) {
    let o = strata(&[
        "eval",
        "goals",
        run.to_str().unwrap(),
        "--sample",
        "32",
        "--reaim",
        "4",
        "--radius",
        "0.2",
        "--json",
    ]);
    ok(&o);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (r["reaim"].as_u64(), r["base_steps"].as_u64()),
        (Some(4), Some(20))
    );
    let goals = r["goals"].as_array().unwrap();
    let single_goals = single["goals"].as_array().unwrap();
    for (g, s) in goals.iter().zip(single_goals) {
        assert_eq!(g["goal"], s["goal"], "the same goals");
        let aims = g["aims"].as_array().unwrap();
        assert_eq!(aims.len(), 5, "{g}");
        assert_eq!(aims[0], g["z"]);
        assert!(
            aims.windows(2).all(|w| w[0] != w[1]),
            "a new z at each re-aim: {g}"
        );
    }
    let (reaimed, held) = (
        r["discriminator"]["mean_final_distance"].as_f64().unwrap(),
        single["discriminator"]["mean_final_distance"]
            .as_f64()
            .unwrap(),
    );
    assert!(
        reaimed < 0.5 * held,
        "re-aimed {reaimed} against one z {held}"
    );
    let only_reaimed = goals
        .iter()
        .zip(single_goals)
        .filter(|(g, s)| {
            g["distance"].as_f64().unwrap() <= 0.2 && s["distance"].as_f64().unwrap() > 0.2
        })
        .count();
    assert!(
        only_reaimed >= 4,
        "{only_reaimed} goals reached only re-aimed: {r}"
    );
    let bad = strata(&["eval", "goals", run.to_str().unwrap(), "--reaim", "30"]);
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        stderr(&bad).contains("--reaim 30 is longer than the attempt, 20"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn metra_with_the_controllability_distance_fits_its_model_beats_random_and_resumes_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let sets = ["train.epochs=10", "metra.distance=controllability"];
    let a = nav2d_metra(tmp.path(), "a", &sets, &[]);
    let s = summary(&a);
    let ratio = s["coverage_ratio"].as_f64().unwrap();
    // 3.49 at 10 epochs (342 cells against 98), 3.51 at 15.
    assert!(ratio >= 2.0, "coverage ratio {ratio}: {s}");
    let nll: Vec<f64> = column(&a, "density_nll")
        .iter()
        .map(|v| v.parse().expect("the density's fit every epoch"))
        .collect();
    // A model of 0.1-wide steps in 2 numbers: well below a unit Gaussian's 2.84 nats.
    assert!(nll.iter().all(|v| *v < 0.0), "{nll:?}");
    assert_resumes_exactly(tmp.path(), &a, &sets);
}
