//! The image and the compose cluster (`deploy/`), against a real Docker engine. Where no
//! engine answers the test says SKIPPED on stderr and passes, except in CI (`CI=true`, set by
//! `.ci/run`), where it fails; on this project's machines the engine is there.
//!
//! The image is built offline (`deploy/build-images --mode offline`) from this test build's
//! own binaries, so that it needs no registry and no second build. `STRATA_TEST_IMAGE=TAG`
//! runs the same test on an image built beforehand instead (say, by `deploy/build-images
//! --mode dockerfile`), and leaves it in place.

mod common;

use common::{
    actor_transports, assert_in_proportion, free_port, host_of, repo, skip_outside_ci, summary,
};
use serde_json::Value;
use std::os::unix::fs::MetadataExt;
use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn docker_answers() -> bool {
    Command::new("docker")
        .args(["version", "--format", "{{.Server.Version}}"])
        .output()
        .is_ok_and(|o| o.status.success())
}

fn run(program: &str, args: &[&str], env: &[(&str, &str)]) -> Output {
    Command::new(program)
        .args(args)
        .envs(env.iter().copied())
        .current_dir(repo())
        .output()
        .unwrap_or_else(|e| panic!("running {program}: {e}"))
}

fn succeeded(what: &str, out: &Output) -> String {
    assert!(
        out.status.success(),
        "{what}: {}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// `docker compose` (Compose v2), or `docker-compose` (v1) where only that is installed.
fn compose() -> Vec<&'static str> {
    if run("docker", &["compose", "version"], &[]).status.success() {
        vec!["docker", "compose"]
    } else {
        vec!["docker-compose"]
    }
}

/// The image and the compose project of this test, removed however it ends.
struct Deployment {
    tag: String,
    /// The test built the image, so removes it.
    own_image: bool,
    project: String,
    env: Vec<(&'static str, String)>,
    /// How this machine calls Compose ([`compose`]).
    compose: Vec<&'static str>,
}

impl Deployment {
    fn compose(&self, args: &[&str]) -> Output {
        let cmd = &self.compose;
        let mut all = cmd[1..].to_vec();
        all.extend(["-p", &self.project, "-f", "deploy/docker-compose.yml"]);
        all.extend(args);
        let env: Vec<(&str, &str)> = self.env.iter().map(|(k, v)| (*k, v.as_str())).collect();
        run(cmd[0], &all, &env)
    }
}

impl Deployment {
    /// `up -d` with this many learner, actor and remote-actor workers.
    fn scale(&self, learners: u32, actors: u32, remote: u32) -> Output {
        let counts = [
            format!("learner={learners}"),
            format!("actor={actors}"),
            format!("remote-actor={remote}"),
        ];
        let mut args = vec!["--profile", "remote", "up", "-d"];
        for c in &counts {
            args.extend(["--scale", c]);
        }
        self.compose(&args)
    }
}

impl Drop for Deployment {
    fn drop(&mut self) {
        let _ = self.compose(&["down", "-v", "--timeout", "30"]);
        if self.own_image {
            let _ = run("docker", &["rmi", "-f", &self.tag], &[]);
        }
    }
}

/// The compose cluster's token: its health check, the host's CLI and the run processes use it.
const TOKEN: &str = "compose-test-token";

/// `strata ARGS` on the host, with the cluster's token.
fn strata(args: &[&str]) -> Output {
    run(
        env!("CARGO_BIN_EXE_strata"),
        args,
        &[("STRATA_TOKEN", TOKEN)],
    )
}

fn json(url: &str, args: &[&str]) -> Value {
    let mut all = vec!["run", "--coordinator", url, "--json"];
    all.extend(args);
    serde_json::from_str(&succeeded("strata run", &strata(&all))).unwrap()
}

/// A nav2d run of 15 epochs with 2 actors and a checkpoint every epoch; its id.
fn start_run(url: &str, name: &str, epochs: usize) -> String {
    let mut args = common::nav2d_start(epochs, name);
    args.extend(["--actors".into(), "2".into()]);
    let run = json(url, &args.iter().map(String::as_str).collect::<Vec<_>>());
    run["id"].to_string()
}

fn wait_for(url: &str, id: &str, done: impl Fn(&Value) -> bool) -> Value {
    common::wait_for(
        &format!("run {id}"),
        Duration::from_secs(300),
        Duration::from_millis(300),
        || json(url, &["status", id]),
        done,
    )
}

fn docker_kill(container: &str) -> Output {
    run("docker", &["kill", container], &[])
}

#[test]
fn the_image_trains_and_compose_serves_a_cluster_from_the_host() {
    if !docker_answers() {
        skip_outside_ci(
            "the_image_trains_and_compose_serves_a_cluster_from_the_host",
            "no Docker engine answers (`docker version`)",
        );
        return;
    }
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_strata")).parent().unwrap();
    let port = free_port().to_string();
    let http_port = free_port().to_string();
    let given = std::env::var("STRATA_TEST_IMAGE")
        .ok()
        .filter(|t| !t.is_empty());
    let tag = given
        .clone()
        .unwrap_or_else(|| format!("strata:test-{}", std::process::id()));
    let d = Deployment {
        project: format!("stratatest{}", std::process::id()),
        env: vec![
            ("STRATA_IMAGE", tag.clone()),
            ("STRATA_PORT", port.clone()),
            ("STRATA_HTTP_PORT", http_port.clone()),
            ("STRATA_TOKEN", TOKEN.into()),
        ],
        tag,
        own_image: given.is_none(),
        compose: compose(),
    };
    if d.own_image {
        let built = succeeded(
            "deploy/build-images",
            &run(
                "deploy/build-images",
                &[
                    "--mode",
                    "offline",
                    "--bin-dir",
                    bin_dir.to_str().unwrap(),
                    "--tag",
                    &d.tag,
                ],
                &[],
            ),
        );
        assert!(
            built.contains("offline") && built.contains("image size"),
            "{built}"
        );
    } else {
        eprintln!("using the image {} (STRATA_TEST_IMAGE)", d.tag);
    }

    // `strata train` in the image, on a host directory, as the host's user.
    let out = tempfile::tempdir().unwrap();
    let owner = out.path().metadata().unwrap();
    let user = format!("{}:{}", owner.uid(), owner.gid());
    let volume = format!("{}:/data", out.path().display());
    let train = |config: &str, sets: &[&str], dir: &str| {
        let mut args = vec![
            "run", "--rm", "--user", &user, "-v", &volume, &d.tag, "train",
        ];
        args.extend(["--config", config, "--out", dir, "--quiet"]);
        for s in sets {
            args.extend(["--set", s]);
        }
        succeeded("docker run ... train", &run("docker", &args, &[]));
    };
    train(
        "/opt/strata/configs/nav2d.toml",
        &["train.epochs=15"],
        "/data/nav",
    );
    let s = summary(&out.path().join("nav"));
    let ratio = s["coverage_ratio"].as_f64().unwrap();
    assert!(ratio >= 1.8, "the bar of tests/train.rs at 15 epochs: {s}");
    // MuJoCo and the model files are inside.
    train(
        "/opt/strata/configs/fetch-push.toml",
        &[
            "train.epochs=1",
            "collect.steps_per_epoch=200",
            "eval.rollouts=2",
        ],
        "/data/fetch",
    );
    assert_eq!(summary(&out.path().join("fetch"))["env_steps"], 200);

    // The compose cluster, driven from the host by this build's `strata run`: a
    // coordinator, two learner workers (one spare), an actor worker that shares the
    // learners' shared memory and one that does not (`remote-actor`, as on another host).
    succeeded("compose up", &d.scale(2, 1, 1));
    let url = format!("http://127.0.0.1:{port}");
    let start = Instant::now();
    loop {
        let health = strata(&["health", "--coordinator", &url]);
        if health.status.success() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "the coordinator never got healthy: {}",
            String::from_utf8_lossy(&health.stderr)
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let container = succeeded("compose ps", &d.compose(&["ps", "-q", "coordinator"]));
    let container = container.trim();
    let published = succeeded("docker port", &run("docker", &["port", container], &[]));
    let mut published: Vec<&str> = published.lines().collect();
    published.sort_unstable();
    assert_eq!(
        published,
        [
            format!("50051/tcp -> 127.0.0.1:{port}"),
            format!("8080/tcp -> 127.0.0.1:{http_port}"),
        ],
        "gRPC and the dashboard, published on loopback only"
    );

    // Without the token nothing answers.
    let anonymous = run(
        env!("CARGO_BIN_EXE_strata"),
        &["run", "--coordinator", &url, "list"],
        &[],
    );
    assert!(
        !anonymous.status.success()
            && String::from_utf8_lossy(&anonymous.stderr).contains("Unauthenticated"),
        "{anonymous:?}"
    );

    // A run with 2 actors, each in a container of its own, as the core test trains it: one
    // over shared memory, the other (which finds itself in another shared-memory domain)
    // over gRPC, both in proportion to what they produce.
    let id = start_run(&url, "clean", 40);
    // Sampled while it runs, past its start: 28 epochs of slack for the poll.
    let running = wait_for(&url, &id, |r| {
        r["epoch"].as_u64() >= Some(12) && r["state"] == "RUNNING"
    });
    let mut transports = actor_transports(&running);
    transports.sort();
    assert_eq!(transports, ["grpc", "shm"], "{running}");
    assert_in_proportion(&running);
    let done = wait_for(&url, &id, |r| r["state"] != "RUNNING");
    assert_eq!(done["state"], "SUCCEEDED", "{done}");
    // The dashboard's API shows it, with the token only.
    let dashboard = format!("127.0.0.1:{http_port}");
    assert_eq!(common::http::get(&dashboard, "/api/runs").status, 401);
    let bearer = format!("Bearer {TOKEN}");
    let runs = common::http::request(
        &dashboard,
        "GET",
        "/api/runs",
        &[("Authorization", &bearer)],
        None,
    )
    .json();
    assert!(
        runs["runs"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r["id"].as_u64() == id.parse().ok() && r["state"] == "SUCCEEDED"),
        "{runs}"
    );
    // summary.json, read off the volume.
    let copied = tempfile::tempdir().unwrap();
    let from = format!(
        "{container}:/data/{}/summary.json",
        done["out_dir"].as_str().unwrap()
    );
    succeeded(
        "docker cp",
        &run(
            "docker",
            &["cp", &from, copied.path().to_str().unwrap()],
            &[],
        ),
    );
    let s = summary(copied.path());
    assert_eq!(s["coverage_ratio"], done["summary"]["coverage_ratio"]);
    assert!(
        s["coverage_ratio"].as_f64().unwrap() >= 1.5,
        "the bar of tests/cli.rs's run with two actors (ahead of the learner by up to their \
         buffers): {s}"
    );

    // Containers die mid-run: an actor's, then the learner's. A spare worker takes each job;
    // the learner resumes from its checkpoint in the volume.
    succeeded("compose scale", &d.scale(2, 2, 1));
    // Long enough that both kills land mid-run (an epoch takes about 0.5 s on a fast
    // machine; a lost container is noticed only when its worker stops answering).
    let id = start_run(&url, "faults", 60);
    let running = wait_for(&url, &id, |r| r["epoch"].as_u64() >= Some(3));
    let actor = host_of(&running, "actor", 0);
    succeeded("docker kill actor", &docker_kill(&actor));
    wait_for(&url, &id, |r| {
        let host = host_of(r, "actor", 0);
        !host.is_empty() && host != actor
    });
    let running = wait_for(&url, &id, |r| r["epoch"].as_u64() >= Some(6));
    let learner = host_of(&running, "learner", 0);
    succeeded("docker kill learner", &docker_kill(&learner));
    let done = wait_for(&url, &id, |r| r["state"] != "RUNNING");
    assert_eq!(done["state"], "SUCCEEDED", "{done}");
    assert_eq!(
        (
            done["epoch"].as_u64(),
            done["env_steps"].as_u64(),
            done["learner_restarts"].as_u64()
        ),
        (Some(60), Some(60_000), Some(1)),
        "{done}"
    );
    let ratio = done["summary"]["coverage_ratio"].as_f64().unwrap();
    assert!(
        ratio >= common::FAULT_BAR,
        "beats random actions, as tests/cli.rs's killed processes do: {done}"
    );
    let events = succeeded(
        "watch",
        &strata(&["run", "--coordinator", &url, "watch", &id]),
    );
    for wanted in [
        "left actor 0: lost with its worker",
        "restart learner lost with its worker",
    ] {
        assert!(events.contains(wanted), "no `{wanted}` in {events}");
    }
    // The registry lost nothing: both runs, every checkpoint of the second registered.
    let listed = json(&url, &["list"]);
    assert_eq!(listed.as_array().unwrap().len(), 2, "{listed}");
    assert!(
        done["last_checkpoint"]
            .as_str()
            .unwrap()
            .ends_with("epoch-000060"),
        "{done}"
    );

    // Down with the volume: the named volume is gone too.
    succeeded(
        "compose down",
        &d.compose(&["down", "-v", "--timeout", "30"]),
    );
    let volumes = succeeded(
        "docker volume ls",
        &run("docker", &["volume", "ls", "-q"], &[]),
    );
    assert!(
        !volumes.lines().any(|v| v.starts_with(&d.project)),
        "{volumes}"
    );
}
