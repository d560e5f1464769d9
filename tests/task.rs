//! End-to-end tests of `strata task`: the real binary on small budgets with fixed seeds, on
//! skills that `strata train` trains first.

mod common;

use common::{deterministic_metrics, layer, ok, stderr, stopped, strata, summary};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Default 2dNav skills, trained once for the tests of this file (15 epochs).
fn nav_skills() -> &'static Path {
    static DIR: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    &DIR.get_or_init(|| {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("skills");
        ok(&strata(&[
            "train",
            "--config",
            "configs/nav2d.toml",
            "--set",
            "train.epochs=15",
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ]));
        (tmp, out)
    })
    .1
}

/// The success rate of a task run's `metrics.csv` row (its sixth column).
fn success_rate(row: &str) -> f64 {
    row.split(',').nth(5).unwrap().parse().unwrap()
}

fn task(args: &[&str]) -> std::process::Output {
    let mut all = vec!["task", "--quiet"];
    all.extend_from_slice(args);
    strata(&all)
}

#[test]
fn a_manager_on_nav2d_skills_reaches_a_nearby_goal_in_a_few_epochs() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("manager");
    let o = task(&[
        "--config",
        "configs/task-nav2d-near.toml",
        "--skills",
        nav_skills().to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    ok(&o);
    let s = summary(&out);
    assert_eq!(s["learner"]["kind"], "skills", "{s}");
    assert_eq!(s["learner"]["layer"], 1, "{s}");
    assert_eq!(s["env_steps"].as_u64(), Some(8000), "{s}");
    // The untrained manager's deterministic skill misses the goal (the first evaluation is
    // after 50 random skills and no update); the trained one reaches it.
    let rows = deterministic_metrics(&out);
    assert_eq!(rows.len(), 9, "header and 8 evaluations: {rows:?}");
    assert_eq!(success_rate(&rows[1]), 0.0, "{rows:?}");
    let (best, last) = (
        s["best_success_rate"].as_f64().unwrap(),
        s["final_success_rate"].as_f64().unwrap(),
    );
    assert!(
        best >= 0.9 && last >= 0.7,
        "success rates: best {best}, last {last}: {s}"
    );
    assert!(
        s["env_steps_to_success_50"]
            .as_u64()
            .is_some_and(|n| n <= 6000),
        "{s}"
    );
    let png = std::fs::read(layer(&out).figure(strata_core::run_dir::Figure::Curves)).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(
        out.join("skills/frozen").is_dir(),
        "the skills travel with the run"
    );
}

/// Flat SAC and a manager on skills alike: stopped after its first evaluation and resumed, a
/// run ends with the metrics of one that ran through.
#[test]
fn a_stopped_task_run_resumes_to_the_metrics_of_an_uninterrupted_one() {
    let tmp = tempfile::tempdir().unwrap();
    let budget = [
        "--set",
        "train.steps=1500",
        "--set",
        "train.eval_every=500",
        "--set",
        "sac.hidden=[64, 64]",
    ];
    let skills = nav_skills().to_str().unwrap();
    for (name, learner) in [
        ("flat", vec!["--flat"]),
        ("skills", vec!["--skills", skills]),
    ] {
        let whole = tmp.path().join(format!("{name}-whole"));
        let mut args = vec!["--config", "configs/task-nav2d-near.toml"];
        args.extend(&learner);
        args.extend_from_slice(&budget);
        let with_out = |dir: &Path| {
            let mut a = args.clone();
            a.extend_from_slice(&["--out", dir.to_str().unwrap()]);
            a.iter().map(|s| s.to_string()).collect::<Vec<_>>()
        };
        let run = |a: Vec<String>| task(&a.iter().map(String::as_str).collect::<Vec<_>>());
        ok(&run(with_out(&whole)));
        let parts = tmp.path().join(format!("{name}-parts"));
        let mut first = with_out(&parts);
        first.extend(["--stop-after".into(), "1".into()]);
        stopped(&run(first));
        ok(&task(&["--resume", parts.to_str().unwrap()]));
        let metrics = deterministic_metrics(&parts);
        assert_eq!(metrics.len(), 4, "{name}: header and 3 evaluations");
        assert_eq!(metrics, deterministic_metrics(&whole), "{name}");
        assert_eq!(summary(&parts)["learner"]["kind"], name);
    }
}

#[test]
fn bad_task_runs_are_refused_with_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let skills = nav_skills().to_str().unwrap();
    let out = |name: &str| tmp.path().join(name).to_str().unwrap().to_string();
    let cases: [(Vec<String>, &str); 4] = [
        (
            vec![
                "--config".into(),
                "configs/task-nav2d-near.toml".into(),
                "--skills".into(),
                skills.into(),
                "--set".into(),
                "env.delta=0.2".into(),
            ],
            "with other settings than the task's [env]",
        ),
        (
            vec![
                "--config".into(),
                "configs/task-nav2d-near.toml".into(),
                "--skills".into(),
                skills.into(),
                "--layer".into(),
                "2".into(),
            ],
            "--layer 2 does not exist; the run's frozen layers are 1 to 1",
        ),
        (
            vec![
                "--config".into(),
                "configs/task-nav2d-near.toml".into(),
                "--flat".into(),
                "--set".into(),
                "task.radius=-1".into(),
            ],
            "`task.radius`: must be positive",
        ),
        (
            vec![
                "--config".into(),
                "configs/task-nav2d-near.toml".into(),
                "--flat".into(),
                "--set".into(),
                "train.speed=2".into(),
            ],
            "unknown field `speed`",
        ),
    ];
    for (i, (args, wanted)) in cases.iter().enumerate() {
        let dir = out(&format!("case{i}"));
        let mut all: Vec<&str> = args.iter().map(String::as_str).collect();
        all.extend(["--out", &dir]);
        let o = task(&all);
        assert_eq!(o.status.code(), Some(1), "{args:?}");
        assert!(stderr(&o).contains(wanted), "{args:?}: {}", stderr(&o));
        assert!(
            !Path::new(&dir).exists(),
            "nothing was written for {args:?}"
        );
    }

    // A run that has frozen nothing yet: stopped after its first epoch.
    let unfinished = tmp.path().join("unfinished");
    stopped(&strata(&[
        "train",
        "--config",
        "configs/nav2d.toml",
        "--set",
        "collect.steps_per_epoch=100",
        "--stop-after",
        "1",
        "--out",
        unfinished.to_str().unwrap(),
        "--quiet",
    ]));
    let o = task(&[
        "--config",
        "configs/task-nav2d-near.toml",
        "--skills",
        unfinished.to_str().unwrap(),
        "--out",
        &out("none"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("no frozen layers yet"),
        "{}",
        stderr(&o)
    );
    let o = task(&["--resume", unfinished.to_str().unwrap()]);
    assert!(
        stderr(&o).contains("is not a task run directory"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn the_discriminators_skill_for_a_goal_gets_closer_than_a_random_one() {
    let skills = nav_skills().to_str().unwrap();
    let o = strata(&["eval", "goals", skills, "--sample", "32", "--json"]);
    ok(&o);
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(r["goals"].as_array().unwrap().len(), 32, "{r}");
    let distance = |who: &str| r[who]["mean_final_distance"].as_f64().unwrap();
    assert!(
        distance("discriminator") < 0.75 * distance("random"),
        "the named skills end nearer their goals: {r}"
    );
    assert!(distance("oracle") < distance("discriminator"), "{r}");
    // Seeded, the best of 64 skills reaches 16 of the 32 goals and a random one none; skills
    // that learned nothing (sac.lr = 1e-12) reach 1 either way. (The named skill reaches 2:
    // too few to hold to a margin, hence its distance above.)
    let success = |who: &str| r[who]["success_rate"].as_f64().unwrap();
    assert!(success("oracle") >= success("random") + 0.25, "{r}");

    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("goals.txt");
    std::fs::write(&file, "0.5 0.5\n0.5\n").unwrap();
    for (args, wanted) in [
        (
            vec!["--layer", "2"],
            "layer 2 does not exist; the run has 1",
        ),
        (
            vec!["--goals", file.to_str().unwrap()],
            "line 2: 1 numbers, expected 2",
        ),
        (vec!["--radius", "0"], "--radius must be positive"),
    ] {
        let mut all = vec!["eval", "goals", skills];
        all.extend(args);
        let o = strata(&all);
        assert_eq!(o.status.code(), Some(1), "{all:?}");
        assert!(stderr(&o).contains(wanted), "{all:?}: {}", stderr(&o));
    }
}

/// Ant METRA skills: configs/ant-metra.toml, seed 1, 2M steps (an hour of a core here), kept
/// as a skills run's config.toml and frozen layer 1 (`summary.json` is that run's: 498 torso
/// cells against random's 68).
const ANT_SKILLS: &str = "tests/fixtures/ant-metra-skills";

/// `ant_goal` with goals in [-12, 12]^2 m: a manager on the Ant skills for 80,000 base steps
/// (3,200 decisions of 25 steps, the first 400 random, one update each after) against random
/// skills on the same 20 evaluation episodes. Seeded, on an AVX2 machine: random skills
/// 0.15, the untrained manager (its first evaluation, before any update) 0.30, the trained
/// one's last three evaluations 0.60 / 0.45 / 0.45, and one that never updates 0.30 at
/// every evaluation; seed 2 0.40 / 0.55 / 0.55. (At 40,000 steps an AVX-512 machine gave
/// 0.45 / 0.45 / 0.55 and this one 0.15 / 0.15 / 0.40: the rounding of the vectorised loops
/// moves a short run that much, so the budget leaves room.)
#[test]
fn a_manager_on_ant_metra_skills_beats_random_skills_on_ant_goal() {
    let near = ["--set", "task.goal_range=12"];
    let mut args = vec!["eval", "task", "--config", "configs/task-ant-goal.toml"];
    args.extend(["--skills", ANT_SKILLS, "--json"]);
    args.extend(near);
    let o = strata(&args);
    ok(&o);
    let zero_shot: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        zero_shot["aimed"].is_null(),
        "no checkpoint, no aiming: {zero_shot}"
    );
    let random = zero_shot["random"]["success_rate"].as_f64().unwrap();

    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("manager");
    let mut args = vec![
        "--config",
        "configs/task-ant-goal.toml",
        "--skills",
        ANT_SKILLS,
    ];
    args.extend(near);
    args.extend([
        "--set",
        "train.steps=80000",
        "--set",
        "train.eval_every=10000",
    ]);
    args.extend(["--set", "train.learning_starts=400", "--set", "sac.steps=1"]);
    args.extend(["--set", "sac.gamma=0.78", "--out", out.to_str().unwrap()]);
    let o = task(&args);
    ok(&o);
    let rows = deterministic_metrics(&out);
    assert_eq!(rows.len(), 9, "header and 8 evaluations: {rows:?}");
    let success: Vec<f64> = rows[1..].iter().map(|row| success_rate(row)).collect();
    let last = success[5..].iter().sum::<f64>() / 3.0;
    let untrained = success[0];
    assert!(
        last >= 0.4 && last >= 2.0 * random && last >= untrained + 0.1,
        "the last three evaluations average {last}: {success:?}; random skills {random}, the \
         untrained manager {untrained}"
    );
}
