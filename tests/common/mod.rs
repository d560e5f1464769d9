//! A real coordinator for the end-to-end tests: `strata up` (or `strata-coordinator`) on a
//! free loopback port with its own data dir, stopped when dropped.

// Each test binary includes this module and uses only part of it.
#![allow(dead_code)]

pub mod http;
pub mod webdriver;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};
use strata_core::{LayerDir, RunDir};

pub struct Coordinator {
    child: Child,
    /// `http://127.0.0.1:PORT`
    pub url: String,
    /// The dashboard's `127.0.0.1:PORT`, when started with `--http`.
    pub http: Option<String>,
    pub data: PathBuf,
}

impl Coordinator {
    /// Start `program` (`strata` runs as `strata up`) serving `data` and wait until it listens.
    pub fn start(program: &str, data: &Path) -> Self {
        Self::start_at(program, data, "127.0.0.1:0")
    }

    /// The same on `listen`: a restarted coordinator must be where its runs' processes dial.
    pub fn start_at(program: &str, data: &Path, listen: &str) -> Self {
        Self::start_with(program, data, listen, &[])
    }

    /// The same with more flags (`--max-runs 1`).
    pub fn start_with(program: &str, data: &Path, listen: &str, flags: &[&str]) -> Self {
        let mut cmd = Command::new(program);
        if program.ends_with("/strata") {
            cmd.arg("up");
        }
        let mut child = cmd
            .args(["--data-dir", data.to_str().unwrap(), "--listen", listen])
            .args(flags)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        let mut stdout = BufReader::new(child.stdout.take().unwrap());
        stdout.read_line(&mut line).unwrap();
        let addr = line
            .split("listening on ")
            .nth(1)
            .and_then(|r| r.split_whitespace().next())
            .unwrap_or_else(|| panic!("no address in `{line}`"));
        assert!(addr.starts_with("127.0.0.1:"), "{line}");
        let http = flags.contains(&"--http").then(|| {
            let mut line = String::new();
            stdout.read_line(&mut line).unwrap();
            line.split("http://")
                .nth(1)
                .map(|r| r.trim().trim_end_matches('/').to_string())
                .unwrap_or_else(|| panic!("no dashboard address in `{line}`"))
        });
        Self {
            child,
            url: format!("http://{addr}"),
            http,
            data: data.to_path_buf(),
        }
    }

    /// SIGTERM (as Ctrl-C): it stops its runs, then itself. Waits for it.
    pub fn terminate(&mut self) -> std::process::ExitStatus {
        self.signal_terminate();
        self.child.wait().unwrap()
    }

    /// SIGTERM, without waiting.
    pub fn signal_terminate(&self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
    }

    /// SIGKILL: a crash, leaving its runs' processes running.
    pub fn kill(&mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return; // killed by the test
        }
        // SIGTERM: the coordinator stops its runs' processes before it exits.
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(30) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A loopback port nothing listens on just now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The run directory of `run` (as `strata run get --json` prints it: its `out_dir` is
/// relative to the coordinator's data dir `data`).
pub fn run_dir(data: &Path, run: &serde_json::Value) -> RunDir {
    let out = run["out_dir"].as_str().expect("out_dir");
    assert!(
        !Path::new(out).is_absolute(),
        "replies carry paths relative to the data dir: {out}"
    );
    RunDir::new(data.join(out))
}

/// The repository root (configs live there).
pub fn repo() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// A test whose tool (Docker, kubectl) is missing: outside CI it is skipped, with the reason
/// on stderr; in CI (`CI=true`, which `.ci/run` sets) it fails, so that a green CI run has
/// made every check.
pub fn skip_outside_ci(test: &str, why: &str) {
    let ci = std::env::var("CI").is_ok_and(|v| v == "true" || v == "1");
    assert!(
        !ci,
        "{test}: {why}; in CI (CI={{true,1}}) a missing tool fails the test"
    );
    eprintln!("SKIPPED {test}: {why}");
}

/// The coverage ratio a nav2d run that lost a process (or was adopted, or ran free) must
/// still reach: runs that learn nothing sit at 0.96-1.03, these tests' runs at 2.3-3.2.
pub const FAULT_BAR: f64 = 1.5;

/// The coverage ratio each layer of the small hierarchy tests' runs (6 epochs a layer) must
/// reach against random skills of its own at its own horizon: they reach 1.50-1.92, runs
/// that learn nothing 0.96-1.03, SAC with its learning rate at 1e-12 0.07-0.21.
pub const LAYER_BAR: f64 = 1.2;

/// Fails the test when `what`, which `scripts/setup-test-deps.sh` installs, is missing (the
/// tests install nothing themselves).
pub fn set_up(what: &str, present: bool) {
    assert!(
        present,
        "{what} is missing: scripts/setup-test-deps.sh installs it (the README's test \
         command, scripts/test.sh, runs it first)"
    );
}

/// Mesa's EGL, through which MuJoCo renders frames offscreen.
pub fn needs_egl() {
    let vendor = Path::new("/usr/share/glvnd/egl_vendor.d/50_mesa.json");
    set_up("Mesa's EGL (Debian's libegl-mesa0)", vendor.exists());
}

/// `strata ARGS`, run from the repository root.
pub fn strata(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_strata"))
        .args(args)
        .current_dir(repo())
        .output()
        .expect("running strata")
}

/// Asserts that a `strata` command succeeded, showing its output otherwise; its stdout.
pub fn ok(out: &Output) -> String {
    ok_of("strata", out)
}

/// Asserts that the command `what` succeeded, showing its output otherwise; its stdout.
pub fn ok_of(what: &str, out: &Output) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({}):\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        stderr(out)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Asserts that a `strata` command stopped on request, resumably (exit code 3).
pub fn stopped(out: &Output) {
    assert_eq!(
        out.status.code(),
        Some(strata_core::exit_code::STOPPED),
        "strata did not stop resumably:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        stderr(out)
    );
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The files of a one-layer run in `dir`, or of one layer whose directory `dir` is.
pub fn layer(dir: &Path) -> LayerDir {
    RunDir::new(dir).layer(1, 1)
}

/// The `summary.json` of a one-layer run in `dir`, or of the layer whose directory `dir` is.
pub fn summary(dir: &Path) -> serde_json::Value {
    let path = layer(dir).summary();
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Looks at `look()` every `every` until `done` holds of it and returns it; fails the test,
/// showing `what` and the last value, once `limit` has passed.
pub fn wait_for(
    what: &str,
    limit: Duration,
    every: Duration,
    mut look: impl FnMut() -> serde_json::Value,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let seen = look();
        if done(&seen) {
            return seen;
        }
        assert!(start.elapsed() < limit, "{what} after {limit:?}: {seen}");
        std::thread::sleep(every);
    }
}

/// metrics.csv without the wall-clock columns.
pub fn deterministic_metrics(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(layer(dir).metrics()).expect("metrics.csv");
    let header: Vec<&str> = text.lines().next().expect("header").split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].starts_with("time_"))
        .collect();
    text.lines()
        .map(|l| {
            keep.iter()
                .map(|&i| l.split(',').nth(i).unwrap_or(""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// `strata run start` arguments of a nav2d run of `epochs` epochs with a checkpoint every
/// epoch, named `name`.
pub fn nav2d_start(epochs: usize, name: &str) -> Vec<String> {
    [
        "start",
        "configs/nav2d.toml",
        "--set",
        &format!("train.epochs={epochs}"),
        "--set",
        "checkpoint.every=1",
        "--name",
        name,
    ]
    .map(String::from)
    .to_vec()
}

/// `strata run ARGS --coordinator URL`, run from the repository root.
pub fn strata_run(url: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_strata"))
        .arg("run")
        .args(args)
        .args(["--coordinator", url])
        .current_dir(repo())
        .stderr(Stdio::inherit())
        .output()
        .unwrap()
}

/// `strata run ARGS --json`, which must succeed and print one JSON value.
pub fn strata_run_json(url: &str, args: &[&str]) -> serde_json::Value {
    let mut all = args.to_vec();
    all.push("--json");
    let out = strata_run(url, &all);
    assert!(out.status.success(), "strata run {args:?}: {}", out.status);
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "strata run {args:?} printed no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// Each actor's share of the batches the learner took, against its share of the batches
/// actors produced: within 20 % of it.
pub fn assert_in_proportion(run: &serde_json::Value) {
    let actors: Vec<&serde_json::Value> = run["members"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["role"] == "actor")
        .collect();
    let total = |key: &str| actors.iter().map(|m| m[key].as_u64().unwrap()).sum::<u64>() as f64;
    let (taken, sent) = (total("batches"), total("batches_sent"));
    for m in &actors {
        let share_taken = m["batches"].as_u64().unwrap() as f64 / taken;
        let share_sent = m["batches_sent"].as_u64().unwrap() as f64 / sent;
        eprintln!(
            "actor {} over {}: {share_taken:.3} of the batches taken, {share_sent:.3} of those sent",
            m["slot"], m["transport"]
        );
        assert!(
            (share_taken - share_sent).abs() <= 0.2 * share_sent,
            "{m}: {share_taken:.3} of what the learner took, {share_sent:.3} of what was sent"
        );
    }
}

/// The process in (`role`, `slot`) of `run`'s status, if its members list one.
pub fn member<'a>(
    run: &'a serde_json::Value,
    role: &str,
    slot: u64,
) -> Option<&'a serde_json::Value> {
    run["members"]
        .as_array()
        .unwrap_or_else(|| panic!("a status without members: {run}"))
        .iter()
        .find(|m| m["role"] == role && m["slot"] == slot)
}

/// Where the process in (`role`, `slot`) of `run` runs (a worker's name, a container's id;
/// empty when it waits for a worker).
pub fn host_of(run: &serde_json::Value, role: &str, slot: u64) -> String {
    member(run, role, slot)
        .and_then(|m| m["host"].as_str())
        .unwrap_or_default()
        .to_string()
}

/// The transport ("shm", "grpc") of each actor of `run`, in slot order.
pub fn actor_transports(run: &serde_json::Value) -> Vec<&str> {
    run["members"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["role"] == "actor")
        .map(|m| m["transport"].as_str().unwrap())
        .collect()
}
