//! End-to-end tests of `strata-coordinator`: a real server on loopback, real gRPC calls,
//! and the learner and actor processes it launches.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use strata_proto::v1::runs_client::RunsClient;
use strata_proto::v1::{ListRunsRequest, Run, RunId, RunState, StartRunRequest};
use tonic::Code;
use tonic::transport::Channel;

struct Server {
    child: Child,
    addr: String,
    _data: tempfile::TempDir,
}

impl Drop for Server {
    fn drop(&mut self) {
        // SIGTERM: the coordinator stops its runs' processes before it exits.
        sigterm(self.child.id());
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(15) {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn sigterm(pid: u32) {
    let _ = Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
}

fn start_server() -> Server {
    let data = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_strata-coordinator"))
        .args(["--data-dir", data.path().to_str().unwrap(), "--listen", "127.0.0.1:0"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.trim().rsplit(' ').next().unwrap().to_string();
    assert!(addr.starts_with("127.0.0.1:"), "{line}");
    Server { child, addr: format!("http://{addr}"), _data: data }
}

/// The shipped default config, as a client would send it.
fn nav2d() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/nav2d.toml")).unwrap()
}

fn start(name: &str, epochs: usize) -> StartRunRequest {
    StartRunRequest { name: name.into(), config_toml: nav2d(), overrides: vec![format!("train.epochs={epochs}"), "checkpoint.every=1".into()], actors: 2 }
}

async fn wait_for(client: &mut RunsClient<Channel>, id: i64, limit: Duration, done: impl Fn(&Run) -> bool) -> Run {
    let start = Instant::now();
    loop {
        let run = client.get_run(RunId { id }).await.unwrap().into_inner();
        if done(&run) {
            return run;
        }
        assert!(start.elapsed() < limit, "run {id} after {limit:?}: {run:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_the_right_code_and_name_the_problem() {
    let server = start_server();
    let mut c = RunsClient::connect(server.addr.clone()).await.unwrap();
    let err = |r: Result<tonic::Response<Run>, tonic::Status>| r.unwrap_err();
    let e = err(c.start_run(StartRunRequest { name: " ".into(), ..start("x", 5) }).await);
    assert_eq!((e.code(), e.message()), (Code::InvalidArgument, "name: must not be empty"));
    let e = err(c.start_run(StartRunRequest { overrides: vec!["sac.learning_rate=1".into()], ..start("x", 5) }).await);
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("learning_rate"), "{}", e.message());
    let e = err(c.start_run(StartRunRequest { overrides: vec!["skills.length=0".into()], ..start("x", 5) }).await);
    assert!(e.code() == Code::InvalidArgument && e.message().contains("skills.length"), "{e:?}");
    let e = err(c.start_run(StartRunRequest { config_toml: "[env\nkind = 3".into(), ..start("x", 5) }).await);
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = err(c.start_run(StartRunRequest { actors: 99, ..start("x", 5) }).await);
    assert!(e.code() == Code::InvalidArgument && e.message().starts_with("actors:"), "{e:?}");
    // Over the server's 4 MB limit: refused by tonic, the server carries on.
    let e = err(c.start_run(StartRunRequest { config_toml: "#".repeat(5 << 20), ..start("x", 5) }).await);
    assert!(e.code() == Code::OutOfRange && e.message().contains("message length too large"), "{e:?}");
    for e in [err(c.get_run(RunId { id: 42 }).await), err(c.stop_run(RunId { id: 42 }).await)] {
        assert_eq!((e.code(), e.message()), (Code::NotFound, "run 42 not found"));
    }
    assert!(c.get_run(RunId { id: 1 }).await.is_err(), "the server is still up, and registered nothing");
    let e = c.list_runs(ListRunsRequest { states: vec![77] }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(c.list_runs(ListRunsRequest::default()).await.unwrap().into_inner().runs.is_empty(), "nothing was registered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_run_started_over_grpc_succeeds_and_another_stops_on_request() {
    let server = start_server();
    let mut c = RunsClient::connect(server.addr.clone()).await.unwrap();
    let run = c.start_run(start("short", 15)).await.unwrap().into_inner();
    assert_eq!(run.state, RunState::Running as i32);
    assert_eq!(run.members.len(), 3, "a learner and two actors: {run:?}");

    let done = wait_for(&mut c, run.id, Duration::from_secs(240), |r| r.state != RunState::Running as i32).await;
    assert_eq!(done.state, RunState::Succeeded as i32, "{done:?}");
    let summary: serde_json::Value = serde_json::from_str(&done.summary_json).unwrap();
    // The same bar as `strata train`'s 15-epoch test.
    assert!(summary["coverage_ratio"].as_f64().unwrap() >= 1.8, "{summary}");
    assert_eq!((done.epoch, done.env_steps), (15, 15_000));
    assert!(done.members.is_empty() && done.last_checkpoint.ends_with("epoch-000015"), "{done:?}");

    let long = c.start_run(start("long", 500)).await.unwrap().into_inner();
    wait_for(&mut c, long.id, Duration::from_secs(120), |r| r.epoch >= 2).await;
    let e = c.delete_run(RunId { id: long.id }).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "a live run is not deleted");
    let asked = Instant::now();
    let stopping = c.stop_run(RunId { id: long.id }).await.unwrap().into_inner();
    assert_eq!(stopping.state, RunState::Stopping as i32);
    let stopped = wait_for(&mut c, long.id, Duration::from_secs(30), |r| r.state == RunState::Stopped as i32).await;
    assert!(asked.elapsed() < Duration::from_secs(5), "stopped after {:?}", asked.elapsed());
    assert!(stopped.epoch >= 2 && stopped.epoch < 500 && !stopped.last_checkpoint.is_empty() && stopped.members.is_empty(), "{stopped:?}");
    assert!(std::path::Path::new(&stopped.last_checkpoint).exists());

    let listed = c.list_runs(ListRunsRequest { states: vec![RunState::Succeeded as i32] }).await.unwrap().into_inner().runs;
    assert_eq!(listed.iter().map(|r| r.id).collect::<Vec<_>>(), vec![run.id]);
    c.delete_run(RunId { id: run.id }).await.unwrap();
    assert_eq!(c.get_run(RunId { id: run.id }).await.unwrap_err().code(), Code::NotFound);
}
