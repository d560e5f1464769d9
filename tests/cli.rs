//! The `strata` CLI against a local cluster: `strata up` on loopback, runs started, followed,
//! stopped and broken with `strata run ...`, real learner and actor processes under it.

mod common;

use common::{
    Coordinator, actor_transports, assert_in_proportion, host_of, run_dir, strata_run,
    strata_run_json as json,
};
use serde_json::Value;
use std::sync::Mutex;
use std::time::Duration;
use strata_core::exit_code;
use strata_core::run_dir::Figure;

/// One cluster at a time: on 2 cores, parallel runs would slow each other's epochs enough to
/// blur the timing the tests hold them to (a stop within 5 s).
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

fn start(url: &str, epochs: usize, name: &str) -> i64 {
    start_with(url, epochs, name, &[])
}

/// `start` with more `strata run start` arguments.
fn start_with(url: &str, epochs: usize, name: &str, extra: &[&str]) -> i64 {
    let mut args = common::nav2d_start(epochs, name);
    args.extend(extra.iter().map(|a| a.to_string()));
    let run = json(url, &args.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(run["state"], "RUNNING", "{run}");
    run["id"].as_i64().unwrap()
}

fn status(url: &str, id: i64) -> Value {
    json(url, &["status", &id.to_string()])
}

/// Poll `strata run status` until `done` holds.
fn wait_for(url: &str, id: i64, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
    common::wait_for(
        &format!("run {id}"),
        limit,
        Duration::from_millis(200),
        || status(url, id),
        done,
    )
}

fn pid_of(run: &Value, role: &str, slot: u64) -> u64 {
    common::member(run, role, slot)
        .and_then(|m| m["pid"].as_u64())
        .unwrap_or_else(|| panic!("no {role} {slot} in {run}"))
}

fn kill9(pid: u64) {
    assert!(
        std::process::Command::new("kill")
            .arg("-KILL")
            .arg(pid.to_string())
            .status()
            .unwrap()
            .success()
    );
}

fn succeeded(url: &str, id: i64) -> Value {
    let done = wait_for(url, id, Duration::from_secs(300), |r| {
        r["state"] != "RUNNING"
    });
    assert_eq!(done["state"], "SUCCEEDED", "{done}");
    let epochs = done["epochs"].as_u64().unwrap();
    assert_eq!(
        (done["epoch"].as_u64(), done["env_steps"].as_u64()),
        (Some(epochs), Some(epochs * 1000)),
        "{done}"
    );
    assert!(
        done["members"].as_array().unwrap().is_empty(),
        "every process has left: {done}"
    );
    done
}

/// A run whose processes were killed succeeds, still beats random actions, and its events
/// say what happened (each of `wanted` begins one).
fn recovered(url: &str, id: i64, wanted: &[&str]) {
    let done = succeeded(url, id);
    let ratio = done["summary"]["coverage_ratio"].as_f64().unwrap();
    eprintln!("run {id} recovered: coverage ratio {ratio}");
    assert!(
        ratio >= common::FAULT_BAR,
        "learns despite the loss: {done}"
    );
    let events = events(url, id);
    for wanted in wanted {
        assert!(
            events.iter().any(|e| e.starts_with(wanted)),
            "no `{wanted}` in {events:#?}"
        );
    }
}

/// A restarted coordinator adopted the run's three processes and relaunched none.
fn adopted_all_three(url: &str, id: i64) {
    let events = events(url, id);
    assert!(
        events
            .iter()
            .any(|e| e == "coordinator restarted; adopting 3 processes"),
        "{events:#?}"
    );
    assert_eq!(
        events.iter().filter(|e| e.starts_with("joined")).count(),
        3,
        "nothing was relaunched: {events:#?}"
    );
}

fn events(url: &str, id: i64) -> Vec<String> {
    let out = strata_run(url, &["watch", &id.to_string()]);
    assert!(out.status.success());
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(String::from)
        .collect()
}

#[test]
fn a_run_started_with_the_cli_learns_like_strata_train_and_another_stops_on_request() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    // In lockstep (the coordinator launches 2 actors): the result does not depend on how
    // quick each process is.
    let id = start_with(
        &up.url,
        15,
        "short",
        &["--set", "collect.lockstep_actors=2"],
    );

    // `watch` follows the run to its end and prints its events, then the final state.
    let watched = strata_run(&up.url, &["watch", &id.to_string()]);
    assert!(watched.status.success());
    let text = String::from_utf8(watched.stdout).unwrap();
    for line in [
        "state RUNNING",
        "joined learner 0",
        "joined actor 1",
        "epoch 15:",
        "checkpoint ",
        "state SUCCEEDED",
        &format!("run {id} SUCCEEDED"),
    ] {
        assert!(
            text.contains(line),
            "no `{line}` in the watch output:\n{text}"
        );
    }

    let done = succeeded(&up.url, id);
    // `strata train`'s 15-epoch bar. Without lockstep the actors ran ahead of the learner by
    // up to their buffers and this run measured 2.44 to 2.57 on two free cores but 1.66 on a
    // loaded machine.
    let ratio = done["summary"]["coverage_ratio"].as_f64().unwrap();
    eprintln!("coverage ratio {ratio}");
    assert!(ratio >= 1.8, "coverage ratio {ratio}: {done}");
    let run_dir = run_dir(tmp.path(), &done);
    assert!(
        run_dir.summary().exists() && run_dir.layer(1, 1).figure(Figure::Skills).exists(),
        "{done}"
    );
    assert!(
        done["last_checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("epoch-000015")
    );
    assert!(
        done["env_steps_per_s"].as_f64().unwrap() > 0.0
            && done["updates_per_s"].as_f64().unwrap() > 0.0,
        "{done}"
    );
    let logs = json(&up.url, &["logs", &id.to_string(), "--role", "learner"]);
    assert!(
        logs[0]["text"].as_str().unwrap().contains("epoch 15/15"),
        "{logs}"
    );

    // The exported policy is the final checkpoint's, under the names the actors' policy uses.
    let file = tmp.path().join("policy.safetensors");
    let exported = json(
        &up.url,
        &["export", &id.to_string(), "--out", file.to_str().unwrap()],
    );
    assert_eq!(
        (
            exported["epoch"].as_u64(),
            exported["policy_version"].as_u64()
        ),
        (Some(15), Some(15)),
        "{exported}"
    );
    // The figures come along, byte for byte.
    let figures = tmp.path().join("policy-figures");
    assert_eq!(exported["figures_dir"], figures.display().to_string());
    let names: Vec<&str> = exported["figures"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    for figure in Figure::ALL {
        let name = run_dir.layer(1, 1).figure(figure);
        let name = name.file_name().unwrap().to_str().unwrap();
        let local = format!("layer-1/{name}");
        assert!(names.contains(&local.as_str()), "{local}: {names:?}");
        assert_eq!(
            std::fs::read(figures.join(&local)).unwrap(),
            std::fs::read(run_dir.layer(1, 1).figures().join(name)).unwrap()
        );
    }
    let policy = candle_core::safetensors::load(&file, &candle_core::Device::Cpu).unwrap();
    let checkpoint = candle_core::safetensors::load(
        run_dir.layer(1, 1).checkpoints().epoch(15).tensors(),
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let mut names: Vec<&String> = policy.keys().collect();
    names.sort();
    assert_eq!(
        names,
        [
            "actor.fc1.bias",
            "actor.fc1.weight",
            "actor.fc2.bias",
            "actor.fc2.weight",
            "actor.fc3.bias",
            "actor.fc3.weight"
        ]
    );
    for (name, t) in &policy {
        let saved = &checkpoint[&format!("weights/{name}")];
        assert_eq!(
            t.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            saved.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            "{name}"
        );
    }

    let long = start(&up.url, 500, "long");
    wait_for(&up.url, long, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(2)
    });
    let stopped = json(&up.url, &["stop", &long.to_string()]);
    assert_eq!(stopped["state"], "STOPPED", "{stopped}");
    let checkpoint = stopped["last_checkpoint"].as_str().unwrap();
    let epoch = stopped["epoch"].as_u64().unwrap();
    // Stopped where it was, not after its 500 epochs (an epoch count, not a clock).
    assert!(epoch < 250, "the stop waited for the run: {stopped}");
    assert!(
        checkpoint.ends_with(&format!("epoch-{epoch:06}")) && tmp.path().join(checkpoint).exists(),
        "the final checkpoint is the last epoch's: {stopped}"
    );
    // `watch` ends as the run did: a stopped run's exit code is the resumable one.
    let watched = strata_run(&up.url, &["watch", &long.to_string()]);
    assert_eq!(
        watched.status.code(),
        Some(exit_code::STOPPED),
        "{}",
        String::from_utf8_lossy(&watched.stdout)
    );

    let listed = json(&up.url, &["list", "--state", "succeeded"]);
    assert_eq!(
        listed
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_i64().unwrap())
            .collect::<Vec<_>>(),
        vec![id]
    );
    let missing = strata_run(&up.url, &["status", "99"]);
    assert!(!missing.status.success());
}

#[test]
fn a_killed_actor_is_replaced_and_a_killed_learner_restarts_from_its_checkpoint() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    let id = start(&up.url, 15, "faults");

    let run = wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(3)
    });
    let actor = pid_of(&run, "actor", 0);
    kill9(actor);
    wait_for(&up.url, id, Duration::from_secs(30), |r| {
        r["members"]
            .as_array()
            .unwrap()
            .iter()
            .any(|m| m["role"] == "actor" && m["slot"] == 0 && m["pid"].as_u64() != Some(actor))
    });

    let run = wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(6)
    });
    let learner = pid_of(&run, "learner", 0);
    kill9(learner);
    let restarted = wait_for(&up.url, id, Duration::from_secs(30), |r| {
        r["learner_restarts"] == 1
            && r["members"]
                .as_array()
                .unwrap()
                .iter()
                .any(|m| m["role"] == "learner" && m["pid"].as_u64() != Some(learner))
    });
    assert_eq!(restarted["state"], "RUNNING");

    recovered(
        &up.url,
        id,
        &[
            "left actor 0: killed by signal 9",
            "left learner 0: killed by signal 9",
            "restart learner killed by signal 9; restarting in 1 s from its latest checkpoint",
        ],
    );
}

#[test]
fn a_restarted_coordinator_adopts_the_running_processes_and_the_run_finishes() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let mut up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    let id = start(&up.url, 15, "adopted");
    let before = wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(4)
    });
    up.kill();

    let mut up = Coordinator::start_at(
        env!("CARGO_BIN_EXE_strata"),
        &up.data.clone(),
        up.url.trim_start_matches("http://"),
    );
    let listed = json(&up.url, &["list"]);
    let run = &listed[0];
    assert_eq!(
        (run["id"].as_i64(), run["state"].as_str()),
        (Some(id), Some("RUNNING")),
        "the registry survived: {listed}"
    );
    // (What they say of their streams comes with their next heartbeats.)
    let processes = |run: &Value| -> Vec<(Value, Value, Value)> {
        let members = run["members"].as_array().unwrap().iter();
        members
            .map(|m| (m["role"].clone(), m["slot"].clone(), m["pid"].clone()))
            .collect()
    };
    assert_eq!(
        processes(run),
        processes(&before),
        "the same processes, now adopted: {run}"
    );
    // They keep the secrets they were launched with: the learner's pid alone is no member.
    assert_eq!(
        forged_heartbeat(&up.url, id, pid_of(run, "learner", 0)),
        tonic::Code::PermissionDenied
    );
    let done = succeeded(&up.url, id);
    assert!(
        done["summary"]["coverage_ratio"].as_f64().unwrap() >= common::FAULT_BAR,
        "{done}"
    );
    adopted_all_three(&up.url, id);

    // Ctrl-C (SIGTERM) of `strata up` stops its runs cleanly: each learner checkpoints and
    // reports, every process ends, and the registry says why.
    let long = start(&up.url, 500, "interrupted");
    let running = wait_for(&up.url, long, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(2)
    });
    assert!(up.terminate().success());
    for m in running["members"].as_array().unwrap() {
        let pid = m["pid"].as_u64().unwrap();
        assert!(
            !std::path::Path::new(&format!("/proc/{pid}")).exists(),
            "{m} is still there"
        );
    }
    let up = Coordinator::start_at(
        env!("CARGO_BIN_EXE_strata"),
        &up.data.clone(),
        up.url.trim_start_matches("http://"),
    );
    let stopped = status(&up.url, long);
    assert_eq!(stopped["state"], "STOPPED", "{stopped}");
    assert_eq!(
        stopped["reason"],
        "the coordinator shut down (checkpoint kept)"
    );
    let epoch = stopped["epoch"].as_u64().unwrap();
    assert!(
        stopped["last_checkpoint"]
            .as_str()
            .unwrap()
            .ends_with(&format!("epoch-{epoch:06}")),
        "the final checkpoint is registered: {stopped}"
    );
}

/// A heartbeat for run `id`'s learner `pid` with a made-up secret: the code it is answered.
fn forged_heartbeat(url: &str, id: i64, pid: u64) -> tonic::Code {
    use strata_proto::v1::members_client::MembersClient;
    use strata_proto::v1::{HeartbeatRequest, Role};
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let mut members = MembersClient::connect(url.to_string()).await.unwrap();
        let beat = HeartbeatRequest {
            run_id: id,
            role: Role::Learner as i32,
            slot: 0,
            pid: pid as u32,
            token: "0".repeat(32),
            ..Default::default()
        };
        match members.heartbeat(beat).await {
            Ok(_) => tonic::Code::Ok,
            Err(e) => e.code(),
        }
    })
}

/// A coordinator restarted on another address: the processes it adopted still dial the old
/// one, so they fall silent; after the heartbeat timeout it kills them and relaunches the run
/// where it can reach it, the learner from its latest checkpoint.
#[test]
fn a_coordinator_restarted_elsewhere_relaunches_the_processes_that_cannot_reach_it() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let mut up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    let id = start(&up.url, 15, "moved");
    wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(3)
    });
    up.kill();
    let moved = Coordinator::start(env!("CARGO_BIN_EXE_strata"), &up.data.clone());
    assert_ne!(moved.url, up.url);
    recovered(
        &moved.url,
        id,
        &[
            "coordinator restarted; adopting 3 processes",
            "restart learner no heartbeat for 10 s; killed; restarting in 1 s from its latest checkpoint",
        ],
    );
    assert_eq!(status(&moved.url, id)["learner_restarts"], 1);
}

/// Adam's first step of 1e300 overflows the networks: the learner stops at the NaN loss, the
/// run fails naming its log, and `strata run watch` exits 1.
#[test]
fn a_run_whose_loss_turns_nan_fails_and_watching_it_exits_1() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let up = Coordinator::start(env!("CARGO_BIN_EXE_strata"), tmp.path());
    let id = start_with(&up.url, 3, "overflow", &["--set", "sac.lr=1e300"]);
    let watched = strata_run(&up.url, &["watch", &id.to_string()]);
    assert_eq!(
        watched.status.code(),
        Some(exit_code::FAILED),
        "{}",
        String::from_utf8_lossy(&watched.stdout)
    );
    let failed = status(&up.url, id);
    assert_eq!(failed["state"], "FAILED", "{failed}");
    let log = format!("runs/{id}-learner-0.log");
    let reason = failed["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("learner ") && reason.ends_with(&format!("(log: {log})")),
        "{reason}"
    );
    let text = std::fs::read_to_string(tmp.path().join(&log)).unwrap();
    assert!(
        text.contains("loss is NaN at epoch 1")
            && text.contains("the last good checkpoint is kept"),
        "{text}"
    );
}

/// `strata up --workers` on a free loopback port.
fn workers_coordinator(data: &std::path::Path) -> Coordinator {
    Coordinator::start_with(
        env!("CARGO_BIN_EXE_strata"),
        data,
        "127.0.0.1:0",
        &["--workers"],
    )
}

/// `strata worker` processes, each as a container would hold one: SIGKILLed with its job
/// when the test kills it, SIGTERMed (its job stops with a checkpoint) when dropped.
struct Workers(Vec<(String, std::process::Child)>);

impl Workers {
    /// One `strata worker` per (name, role) of `roles`, on the coordinator at `url`.
    fn start(url: &str, data: &std::path::Path, roles: &[(&str, &str)]) -> Self {
        let mut workers = Self(Vec::new());
        for (name, role) in roles {
            workers.add(url, data, name, role, "auto");
        }
        workers
    }

    /// One more, whose actor jobs use `transport`.
    fn add(&mut self, url: &str, data: &std::path::Path, name: &str, role: &str, transport: &str) {
        let child = std::process::Command::new(env!("CARGO_BIN_EXE_strata"))
            .args([
                "worker",
                "--role",
                role,
                "--name",
                name,
                "--coordinator",
                url,
            ])
            .arg("--data-dir")
            .arg(data)
            .args(["--transport", transport])
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        self.0.push((name.to_string(), child));
    }

    /// The worker `name` dies with the job it runs (pid `job`), as a killed container.
    fn kill(&mut self, name: &str, job: u64) {
        let at = self.0.iter().position(|(n, _)| n == name).unwrap();
        let (_, mut child) = self.0.remove(at);
        child.kill().unwrap();
        child.wait().unwrap();
        kill9(job);
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        for (_, child) in &mut self.0 {
            let _ = std::process::Command::new("kill")
                .arg(child.id().to_string())
                .status();
            let _ = child.wait();
        }
    }
}

#[test]
fn workers_take_the_jobs_and_a_spare_takes_over_from_one_that_is_lost() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let up = workers_coordinator(tmp.path());
    // One spare of each role.
    let mut workers = Workers::start(
        &up.url,
        tmp.path(),
        &[
            ("learner-a", "learner"),
            ("learner-b", "learner"),
            ("actor-a", "actor"),
            ("actor-b", "actor"),
            ("actor-c", "actor"),
        ],
    );
    // Long enough that both losses land mid-run: an epoch takes about 0.5 s on a fast
    // machine, and a worker's loss is noticed only when it stops answering.
    let id = start(&up.url, 60, "workers");
    let run = wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(3)
    });
    // Every process runs on a worker, none on the coordinator's host.
    let hosts: Vec<String> = [("learner", 0), ("actor", 0), ("actor", 1)]
        .iter()
        .map(|(role, slot)| host_of(&run, role, *slot))
        .collect();
    assert!(
        hosts[0].starts_with("learner-") && hosts[1..].iter().all(|h| h.starts_with("actor-")),
        "{run}"
    );

    let lost = host_of(&run, "actor", 0);
    workers.kill(&lost, pid_of(&run, "actor", 0));
    let replaced = wait_for(&up.url, id, Duration::from_secs(30), |r| {
        let host = host_of(r, "actor", 0);
        !host.is_empty() && host != lost
    });
    assert_ne!(
        host_of(&replaced, "actor", 0),
        host_of(&replaced, "actor", 1)
    );

    let run = wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(6)
    });
    let lost = host_of(&run, "learner", 0);
    workers.kill(&lost, pid_of(&run, "learner", 0));
    let restarted = wait_for(&up.url, id, Duration::from_secs(30), |r| {
        r["learner_restarts"] == 1 && !host_of(r, "learner", 0).is_empty()
    });
    assert_ne!(host_of(&restarted, "learner", 0), lost);

    recovered(
        &up.url,
        id,
        &[
            "left actor 0: lost with its worker",
            "left learner 0: lost with its worker",
            "restart learner lost with its worker, which stopped answering; restarting in 1 s",
        ],
    );
    // The learner's log is where it always is, though a worker wrote it.
    let logs = json(&up.url, &["logs", &id.to_string(), "--role", "learner"]);
    assert!(
        logs[0]["text"].as_str().unwrap().contains("epoch 60/60"),
        "{logs}"
    );

    // The coordinator dies mid-run and comes back on its address: the workers tell it which
    // jobs they run, it adopts them, and nothing is relaunched.
    let mut up = up;
    let id = start(&up.url, 15, "adopted");
    wait_for(&up.url, id, Duration::from_secs(120), |r| {
        r["epoch"].as_u64() >= Some(4)
    });
    up.kill();
    let up = Coordinator::start_with(
        env!("CARGO_BIN_EXE_strata"),
        &up.data.clone(),
        up.url.trim_start_matches("http://"),
        &["--workers"],
    );
    let adopted = wait_for(&up.url, id, Duration::from_secs(30), |r| {
        ["learner", "actor"]
            .iter()
            .all(|role| !host_of(r, role, 0).is_empty())
    });
    assert_eq!(adopted["state"], "RUNNING", "{adopted}");
    succeeded(&up.url, id);
    adopted_all_three(&up.url, id);
    drop(workers);

    // A coordinator that forks its processes has no work to give.
    let forking = Coordinator::start(
        env!("CARGO_BIN_EXE_strata"),
        tmp.path().join("forks").as_path(),
    );
    let refused = std::process::Command::new(env!("CARGO_BIN_EXE_strata"))
        .args(["worker", "--role", "actor", "--coordinator", &forking.url])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && stderr.contains("start it with --workers"),
        "{stderr}"
    );
}

#[test]
fn actors_over_shared_memory_and_grpc_feed_one_learner_in_proportion() {
    let _one = exclusive();
    let tmp = tempfile::tempdir().unwrap();
    let up = workers_coordinator(tmp.path());
    // Shared memory where it reaches (all of them, on one host), gRPC where told to; as many
    // actor workers as a run has actors, half of each kind.
    let mut workers = Workers::start(&up.url, tmp.path(), &[("learner", "learner")]);
    for (actors, more) in [(2, ["shm-a", "grpc-a"]), (4, ["shm-b", "grpc-b"])] {
        for name in more {
            let transport = if name.starts_with("shm-a") {
                "auto"
            } else {
                &name[..name.len() - 2]
            };
            workers.add(&up.url, tmp.path(), name, "actor", transport);
        }
        let id = json(
            &up.url,
            &[
                "start",
                "configs/nav2d.toml",
                "--set",
                "train.epochs=40",
                "--actors",
                &actors.to_string(),
            ],
        )["id"]
            .as_i64()
            .unwrap();
        // Sampled while it runs, past its start: 28 epochs of slack for a 200 ms poll.
        let run = wait_for(&up.url, id, Duration::from_secs(120), |r| {
            r["epoch"].as_u64() >= Some(12) && r["state"] == "RUNNING"
        });
        let transports = actor_transports(&run);
        assert_eq!(transports.len(), actors, "{run}");
        for t in ["shm", "grpc"] {
            assert_eq!(
                transports.iter().filter(|&&x| x == t).count(),
                actors / 2,
                "{run}"
            );
        }
        assert_in_proportion(&run);
        let done = wait_for(&up.url, id, Duration::from_secs(120), |r| {
            r["state"] != "RUNNING"
        });
        assert_eq!(done["state"], "SUCCEEDED", "{done}");
        assert!(
            done["summary"]["coverage_ratio"].as_f64().unwrap() >= common::FAULT_BAR,
            "{done}"
        );
    }
}
