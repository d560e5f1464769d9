//! End-to-end tests of `strata-coordinator` at the gRPC level: a real server on loopback,
//! real gRPC calls (the `strata run` CLI on top of it is tested in `cli.rs`).

mod common;

use common::Coordinator;
use std::time::Duration;
use strata_proto::v1::members_client::MembersClient;
use strata_proto::v1::runs_client::RunsClient;
use strata_proto::v1::{
    ExportWeightsRequest, FetchWeightsRequest, GetLogsRequest, GetRunRequest, HeartbeatRequest,
    ListRunsRequest, RegisterRequest, Role, Run, StartRunRequest, StopRunRequest, WatchRunRequest,
};
use tonic::Code;

fn start_server(data: &tempfile::TempDir) -> Coordinator {
    Coordinator::start(env!("CARGO_BIN_EXE_strata-coordinator"), data.path())
}

/// The shipped default config, as a client would send it.
fn nav2d() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/nav2d.toml"
    ))
    .unwrap()
}

fn start(name: &str, epochs: usize) -> StartRunRequest {
    StartRunRequest {
        name: name.into(),
        config_toml: nav2d(),
        overrides: vec![
            format!("train.epochs={epochs}"),
            "checkpoint.every=1".into(),
        ],
        actors: 2,
        ..Default::default()
    }
}

/// Asks for run `id` every `every` until `done` holds of it and returns it; fails the test,
/// showing `what` and the run, once `limit` has passed.
async fn wait_for_run(
    c: &mut RunsClient<tonic::transport::Channel>,
    id: i64,
    what: &str,
    limit: Duration,
    every: Duration,
    done: impl Fn(&Run) -> bool,
) -> Run {
    let start = std::time::Instant::now();
    loop {
        let r = c.get_run(GetRunRequest { id }).await.unwrap().into_inner();
        if done(&r) {
            return r;
        }
        assert!(start.elapsed() < limit, "{what} after {limit:?}: {r:?}");
        tokio::time::sleep(every).await;
    }
}

/// Every run the coordinator lists.
async fn listed(c: &mut RunsClient<tonic::transport::Channel>) -> Vec<Run> {
    c.list_runs(ListRunsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .runs
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_the_right_code_and_name_the_problem() {
    let data = tempfile::tempdir().unwrap();
    let server = start_server(&data);
    let mut c = RunsClient::connect(server.url.clone()).await.unwrap();
    let err = |r: Result<tonic::Response<Run>, tonic::Status>| r.unwrap_err();
    let e = err(c
        .start_run(StartRunRequest {
            name: " ".into(),
            ..start("x", 5)
        })
        .await);
    assert_eq!(
        (e.code(), e.message()),
        (Code::InvalidArgument, "name: must not be empty")
    );
    let e = err(c
        .start_run(StartRunRequest {
            overrides: vec!["sac.learning_rate=1".into()],
            ..start("x", 5)
        })
        .await);
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("learning_rate"), "{}", e.message());
    let e = err(c
        .start_run(StartRunRequest {
            overrides: vec!["skills.length=0".into()],
            ..start("x", 5)
        })
        .await);
    assert!(
        e.code() == Code::InvalidArgument && e.message().contains("skills.length"),
        "{e:?}"
    );
    let e = err(c
        .start_run(StartRunRequest {
            config_toml: "[env\nkind = 3".into(),
            ..start("x", 5)
        })
        .await);
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = err(c
        .start_run(StartRunRequest {
            actors: 99,
            ..start("x", 5)
        })
        .await);
    assert!(
        e.code() == Code::InvalidArgument && e.message().starts_with("actors:"),
        "{e:?}"
    );
    let mut lockstep = start("x", 5);
    lockstep.overrides.push("collect.lockstep_actors=3".into());
    let e = err(c
        .start_run(StartRunRequest {
            actors: 2,
            ..lockstep
        })
        .await);
    assert!(
        e.code() == Code::InvalidArgument
            && e.message().starts_with("actors:")
            && e.message().contains("collect.lockstep_actors = 3"),
        "{e:?}"
    );
    let e = err(c
        .start_run(StartRunRequest {
            from_layers: 1,
            ..start("x", 5)
        })
        .await);
    assert!(
        e.code() == Code::InvalidArgument && e.message().starts_with("from_run and from_layers"),
        "{e:?}"
    );
    let e = err(c
        .start_run(StartRunRequest {
            from_run: 42,
            from_layers: 1,
            ..start("x", 5)
        })
        .await);
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    let e = err(c
        .start_run(StartRunRequest {
            config_toml: "layers = []".into(),
            ..start("x", 5)
        })
        .await);
    assert!(
        e.code() == Code::InvalidArgument && e.message().contains("empty"),
        "{e:?}"
    );
    // Over the server's 4 MB limit: refused by tonic, the server carries on.
    let e = err(c
        .start_run(StartRunRequest {
            config_toml: "#".repeat(5 << 20),
            ..start("x", 5)
        })
        .await);
    assert!(
        e.code() == Code::OutOfRange && e.message().contains("message length too large"),
        "{e:?}"
    );
    for e in [
        err(c.get_run(GetRunRequest { id: 42 }).await),
        err(c.stop_run(StopRunRequest { id: 42 }).await),
    ] {
        assert_eq!(
            (e.code(), e.message()),
            (Code::NotFound, "run 42 not found")
        );
    }
    assert!(
        c.get_run(GetRunRequest { id: 1 }).await.is_err(),
        "the server is still up, and registered nothing"
    );
    let e = c
        .watch_run(WatchRunRequest {
            id: 42,
            after_event: 0,
        })
        .await
        .unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    let e = c
        .get_logs(GetLogsRequest {
            id: 42,
            role: 77,
            tail_bytes: 0,
        })
        .await
        .unwrap_err();
    assert!(
        e.code() == Code::InvalidArgument && e.message().starts_with("role:"),
        "{e:?}"
    );
    // A process no live run knows (left over from a deleted run, say) is told to stop.
    let mut members = MembersClient::connect(server.url.clone()).await.unwrap();
    let beat = HeartbeatRequest {
        run_id: 42,
        role: Role::Actor as i32,
        slot: 0,
        pid: std::process::id(),
        progress: None,
        token: String::new(),
        ..Default::default()
    };
    let reply = members.heartbeat(beat.clone()).await.unwrap().into_inner();
    assert!(reply.stop);
    let e = members
        .heartbeat(HeartbeatRequest {
            role: Role::Unspecified as i32,
            ..beat
        })
        .await
        .unwrap_err();
    assert!(
        e.code() == Code::InvalidArgument && e.message().starts_with("role:"),
        "{e:?}"
    );
    let who = RegisterRequest {
        run_id: 42,
        role: Role::Actor as i32,
        slot: 0,
        pid: std::process::id(),
        token: String::new(),
    };
    let e = members.register(who).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    // Weights go to members of live runs only; users export them through Runs.
    let e = members
        .fetch_weights(FetchWeightsRequest {
            run_id: 42,
            role: Role::Actor as i32,
            pid: std::process::id(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert!(
        e.code() == Code::FailedPrecondition
            && e.message().contains("not a process of live run 42"),
        "{e:?}"
    );
    let export = |layer, frozen| ExportWeightsRequest {
        id: 42,
        layer,
        frozen,
    };
    let e = c.export_weights(export(0, false)).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    let e = c.export_weights(export(1, true)).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 has no frozen layer 1")
    );
    let e = c
        .list_runs(ListRunsRequest { states: vec![77] })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(listed(&mut c).await.is_empty(), "nothing was registered");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_and_reflection_describe_the_services_without_the_proto_files() {
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let data = tempfile::tempdir().unwrap();
    let server = start_server(&data);
    // Generated without tonic's transport feature: build the channel here.
    let channel = tonic::transport::Endpoint::from_shared(server.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = HealthClient::new(channel.clone());
    for service in ["", "strata.v1.Runs", "strata.v1.Members"] {
        let status = health
            .check(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner()
            .status;
        assert_eq!(status, ServingStatus::Serving as i32, "{service}");
    }
    let e = health
        .check(HealthCheckRequest {
            service: "strata.v1.Nope".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::NotFound);

    // What `grpcurl -plaintext ADDR list` and `describe` ask.
    let mut reflection = ServerReflectionClient::new(channel.clone());
    let ask = |m: MessageRequest| ServerReflectionRequest {
        host: String::new(),
        message_request: Some(m),
    };
    let requests = tokio_stream::iter([
        ask(MessageRequest::ListServices(String::new())),
        ask(MessageRequest::FileContainingSymbol(
            "strata.v1.Runs".into(),
        )),
    ]);
    let mut replies = reflection
        .server_reflection_info(requests)
        .await
        .unwrap()
        .into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) =
        replies.message().await.unwrap().unwrap().message_response
    else {
        panic!("no service list")
    };
    let mut names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "strata.v1.Members",
            "strata.v1.Runs"
        ]
    );
    let Some(MessageResponse::FileDescriptorResponse(files)) =
        replies.message().await.unwrap().unwrap().message_response
    else {
        panic!("no descriptor")
    };
    let file = files.file_descriptor_proto.concat();
    for name in ["StartRun", "WatchRun", "RunEvent", "strata/v1/strata.proto"] {
        assert!(
            file.windows(name.len()).any(|w| w == name.as_bytes()),
            "{name} is not in the descriptor"
        );
    }

    // What Python's grpcio-reflection (v1alpha only) asks.
    use tonic_reflection::pb::v1alpha;
    let mut old = v1alpha::server_reflection_client::ServerReflectionClient::new(channel);
    let mut replies = old
        .server_reflection_info(tokio_stream::iter([v1alpha::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(
                v1alpha::server_reflection_request::MessageRequest::ListServices(String::new()),
            ),
        }]))
        .await
        .unwrap()
        .into_inner();
    let Some(v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
        replies.message().await.unwrap().unwrap().message_response
    else {
        panic!("no v1alpha service list")
    };
    assert!(list.service.iter().any(|s| s.name == "strata.v1.Runs"));
}

/// What a hostile or careless client sends is refused quickly, by name, without the
/// coordinator reading files it names or echoing large inputs, and it stays up.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hostile_requests_are_refused_by_name_and_the_coordinator_stays_up() {
    let data = tempfile::tempdir().unwrap();
    let server = start_server(&data);
    let mut c = RunsClient::connect(server.url.clone()).await.unwrap();
    let refused = |r: Result<tonic::Response<Run>, tonic::Status>| {
        let e = r.unwrap_err();
        assert!(e.message().len() <= 2100, "{} bytes", e.message().len());
        e
    };
    // Once overflowed a worker thread's stack and aborted the coordinator.
    let deep = format!("{}=1", vec!["a"; 20_000].join("."));
    let e = refused(
        c.start_run(StartRunRequest {
            overrides: vec![deep],
            ..start("x", 5)
        })
        .await,
    );
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    let e = refused(c.start_run(start(&"n".repeat(3 << 20), 5)).await);
    assert!(
        e.code() == Code::InvalidArgument && e.message().starts_with("name:"),
        "{e:?}"
    );
    let line = format!("seed = {}", "x".repeat(3 << 20));
    let e = refused(
        c.start_run(StartRunRequest {
            config_toml: line,
            ..start("x", 5)
        })
        .await,
    );
    assert_eq!(e.code(), Code::InvalidArgument);
    // Layout paths are not opened: a FIFO once froze every RPC, and any file was probed.
    let fifo = data.path().join("fifo");
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    for layout in [fifo.to_str().unwrap(), "/etc/shadow", "/dev/zero"] {
        // Opened, a FIFO with no writer would never answer and /dev/zero never end: the
        // timeout only turns that hang into a failure.
        let asked = c.start_run(StartRunRequest {
            config_toml: "[env]\nkind = \"maze\"\n".into(),
            overrides: vec![format!("env.layout={layout}")],
            ..start("x", 5)
        });
        let e = refused(
            tokio::time::timeout(Duration::from_secs(60), asked)
                .await
                .unwrap_or_else(|_| panic!("{layout}: no answer in 60 s")),
        );
        assert!(
            e.code() == Code::InvalidArgument && e.message().contains("not a built-in layout"),
            "{layout}: {e:?}"
        );
    }
    for (set, key) in [
        ("collect.num_envs=100000", "collect.num_envs"),
        ("sac.hidden=[100000, 100000]", "sac.hidden"),
        ("train.epochs=100000000", "train.epochs"),
        ("reward.prior_samples=1000000000000", "reward.prior_samples"),
        ("sac.log_std_min=-inf", "sac.log_std_min"),
        ("env.start=[nan, nan]", "env.start[0]"),
    ] {
        let e = refused(
            c.start_run(StartRunRequest {
                overrides: vec![set.into()],
                ..start("x", 5)
            })
            .await,
        );
        assert!(
            e.code() == Code::InvalidArgument && e.message().contains(&format!("`{key}`")),
            "{set}: {e:?}"
        );
    }
    // Strings that are not UTF-8 are the sender's fault, not an internal error.
    let e = start_run_with_name_bytes(&server.url, vec![0xff, 0xfe]).await;
    assert!(
        e.code() == Code::InvalidArgument && e.message().contains("UTF-8"),
        "{e:?}"
    );
    assert!(
        listed(&mut c).await.is_empty(),
        "still serving, and nothing was registered"
    );
}

/// StartRun with `name` (field 1) carrying raw bytes, which no generated client can send.
async fn start_run_with_name_bytes(url: &str, name: Vec<u8>) -> tonic::Status {
    #[derive(Clone, PartialEq, prost::Message)]
    struct RawStartRun {
        #[prost(bytes = "vec", tag = "1")]
        name: Vec<u8>,
    }
    let channel = tonic::transport::Endpoint::from_shared(url.to_string())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.unwrap();
    grpc.unary::<_, Run, _>(
        tonic::Request::new(RawStartRun { name }),
        "/strata.v1.Runs/StartRun".parse().unwrap(),
        tonic_prost::ProstCodec::default(),
    )
    .await
    .unwrap_err()
}

/// A run never inherits an old run's id or files, its outcome comes from its own learner,
/// a process that merely knows a learner's pid cannot speak for it, replies name paths
/// relative to the data dir, and the coordinator takes on no more runs than it may.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn runs_get_fresh_ids_their_own_outcome_and_no_forged_reports() {
    use strata_proto::v1::{EpochMetrics, LearnerProgress, RunState, Summary};
    let data = tempfile::tempdir().unwrap();
    // Left by a run of a registry that is gone: a forged result where run 1 would write.
    let old = data.path().join("runs/1");
    std::fs::create_dir_all(&old).unwrap();
    std::fs::write(
        old.join("summary.json"),
        r#"{"coverage": 99999, "forged": true}"#,
    )
    .unwrap();
    let server = Coordinator::start_with(
        env!("CARGO_BIN_EXE_strata-coordinator"),
        data.path(),
        "127.0.0.1:0",
        &["--max-runs", "1"],
    );
    let mut c = RunsClient::connect(server.url.clone()).await.unwrap();
    let run = c.start_run(start("fresh", 3)).await.unwrap().into_inner();
    assert_eq!(run.id, 2, "id 1 has a run directory already");
    assert_eq!(run.out_dir, "runs/2");
    let e = c.start_run(start("second", 3)).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");

    // Knowing the learner's pid (GetRun shows it) is not enough to speak for it.
    let learner = run
        .members
        .iter()
        .find(|m| m.role == Role::Learner as i32)
        .unwrap()
        .pid;
    let mut members = MembersClient::connect(server.url.clone()).await.unwrap();
    let forged = HeartbeatRequest {
        run_id: run.id,
        role: Role::Learner as i32,
        slot: 0,
        pid: learner,
        progress: Some(LearnerProgress {
            epoch: 1,
            env_steps: 1,
            metrics: Some(EpochMetrics::default()),
            checkpoint: "/etc".into(),
            checkpoint_epoch: 1,
            summary: Some(Summary {
                coverage: 99999,
                ..Default::default()
            }),
            ..Default::default()
        }),
        token: "0".repeat(32),
        ..Default::default()
    };
    let e = members.heartbeat(forged.clone()).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    let who = RegisterRequest {
        run_id: run.id,
        role: Role::Learner as i32,
        slot: 0,
        pid: learner,
        token: String::new(),
    };
    let e = members.register(who).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    let e = members
        .fetch_weights(FetchWeightsRequest {
            run_id: run.id,
            role: Role::Learner as i32,
            pid: learner,
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");

    let (limit, every) = (Duration::from_secs(120), Duration::from_millis(200));
    let done = wait_for_run(&mut c, run.id, "no end", limit, every, |r| {
        r.state == RunState::Succeeded as i32 || r.state == RunState::Failed as i32
    })
    .await;
    assert_eq!(done.state, RunState::Succeeded as i32, "{}", done.reason);
    let summary = done.summary.unwrap();
    assert_eq!(summary.epochs, 3, "its own summary");
    assert!(summary.coverage < 99999);
    assert!(
        done.last_checkpoint.starts_with("runs/2/") && done.epoch == 3,
        "{}",
        done.last_checkpoint
    );
    let logs = c
        .get_logs(GetLogsRequest {
            id: run.id,
            role: Role::Learner as i32,
            tail_bytes: 100,
        })
        .await
        .unwrap()
        .into_inner()
        .logs;
    assert_eq!(logs[0].path, "runs/2-learner-0.log");
    assert!(!logs[0].text.is_empty() && logs[0].text.len() <= 100);

    // A deleted run's id is not handed out again.
    c.delete_run(strata_proto::v1::DeleteRunRequest { id: run.id })
        .await
        .unwrap();
    let next = c.start_run(start("after", 3)).await.unwrap().into_inner();
    assert_eq!(next.id, 3);
    c.stop_run(StopRunRequest { id: next.id }).await.unwrap();
}

/// With a token and TLS (`deploy/make-certs`), every RPC of every service needs the token,
/// a plain-text client is refused, the run processes authenticate by themselves, and no
/// address beyond loopback is served without a token.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_token_and_tls_guard_every_rpc_of_every_service() {
    use strata_proto::auth::{ClientAuth, Token};
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;

    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    let made =
        std::process::Command::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/make-certs"))
            .arg(&certs)
            .output()
            .unwrap();
    assert!(made.status.success(), "{made:?}");
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "s3cret-token\n").unwrap();
    let path = |p: &std::path::Path| p.to_str().unwrap().to_string();
    let (ca, cert, key) = (
        certs.join("ca.pem"),
        certs.join("cert.pem"),
        certs.join("key.pem"),
    );
    let flags = [
        "--token-file".to_string(),
        path(&token_file),
        "--tls-cert".into(),
        path(&cert),
        "--tls-key".into(),
        path(&key),
        "--tls-ca".into(),
        path(&ca),
    ];
    let flags: Vec<&str> = flags.iter().map(String::as_str).collect();
    let data = dir.path().join("data");
    let server = Coordinator::start_with(
        env!("CARGO_BIN_EXE_strata-coordinator"),
        &data,
        "127.0.0.1:0",
        &flags,
    );
    let url = server.url.replace("http://", "https://");
    let client = |token: Option<&str>| ClientAuth {
        token: token.map(|t| Token::new(t).unwrap()),
        tls_ca: Some(ca.clone()),
        tls_domain: None,
    };
    let timeout = Duration::from_secs(5);

    // Plain text to a TLS server: refused, at the connection or at the first call.
    let listed = match ClientAuth::default().connect(&server.url, timeout).await {
        Ok(channel) => RunsClient::new(channel)
            .list_runs(ListRunsRequest::default())
            .await
            .is_ok(),
        Err(_) => false,
    };
    assert!(
        !listed,
        "a plain-text client listed the runs of a TLS server"
    );

    // TLS without the token, or with a wrong one: UNAUTHENTICATED on every service.
    for token in [None, Some("wrong-token")] {
        let channel = client(token).connect(&url, timeout).await.unwrap();
        let codes = [
            RunsClient::new(channel.clone())
                .list_runs(ListRunsRequest::default())
                .await
                .map(drop),
            MembersClient::new(channel.clone())
                .heartbeat(HeartbeatRequest::default())
                .await
                .map(drop),
            HealthClient::new(channel.clone())
                .check(HealthCheckRequest::default())
                .await
                .map(drop),
            ServerReflectionClient::new(channel)
                .server_reflection_info(tokio_stream::iter([ServerReflectionRequest {
                    host: String::new(),
                    message_request: Some(MessageRequest::ListServices(String::new())),
                }]))
                .await
                .map(drop),
        ]
        .map(|r| r.unwrap_err().code());
        assert_eq!(codes, [Code::Unauthenticated; 4], "token {token:?}");
    }

    // With it: the API answers, and a run whose processes get the token and the CA from
    // the coordinator succeeds.
    let channel = client(Some("s3cret-token"))
        .connect(&url, timeout)
        .await
        .unwrap();
    let mut c = RunsClient::new(channel);
    let run = c
        .start_run(start("over-tls", 3))
        .await
        .unwrap()
        .into_inner();
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    loop {
        let r = c
            .get_run(GetRunRequest { id: run.id })
            .await
            .unwrap()
            .into_inner();
        if r.state == strata_proto::v1::RunState::Succeeded as i32 {
            break;
        }
        assert!(
            r.state == strata_proto::v1::RunState::Running as i32
                && std::time::Instant::now() < deadline,
            "{r:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    drop(server);

    // Beyond loopback, no token: refused before it serves.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_strata-coordinator"))
        .args(["--data-dir", &path(&data), "--listen", "0.0.0.0:0"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("needs a token"),
        "{stderr}"
    );
}

/// The pids of `run`'s members in `role`.
fn pids(run: &Run, role: Role) -> Vec<u32> {
    run.members
        .iter()
        .filter(|m| m.role == role as i32)
        .map(|m| m.pid)
        .collect()
}

/// `kill SIG PID`.
fn signal(sig: &str, pid: u32) {
    std::process::Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
}

/// While it stops its runs on SIGTERM (each learner checkpoints first), the coordinator
/// still answers, and its health says NOT_SERVING.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_says_not_serving_while_the_coordinator_shuts_down() {
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let data = tempfile::tempdir().unwrap();
    let mut server = start_server(&data);
    let mut c = RunsClient::connect(server.url.clone()).await.unwrap();
    let run = c.start_run(start("long", 50)).await.unwrap().into_inner();
    let (limit, every) = (Duration::from_secs(60), Duration::from_millis(100));
    let running = wait_for_run(&mut c, run.id, "no first epoch", limit, every, |r| {
        r.epoch >= 1
    })
    .await;
    // Its actors SIGSTOPped cannot act on SIGTERM, so the shutdown waits out the stop grace
    // period (10 s): the NOT_SERVING window is that long, not a learner's last checkpoint.
    for actor in pids(&running, Role::Actor) {
        signal("-STOP", actor);
    }
    let channel = tonic::transport::Endpoint::from_shared(server.url.clone())
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = HealthClient::new(channel);
    let status = |r: Result<tonic::Response<tonic_health::pb::HealthCheckResponse>, _>| {
        r.map(|r| r.into_inner().status).ok()
    };
    assert_eq!(
        status(health.check(HealthCheckRequest::default()).await),
        Some(ServingStatus::Serving as i32)
    );
    server.signal_terminate();
    let mut seen = Vec::new();
    for _ in 0..500 {
        match status(health.check(HealthCheckRequest::default()).await) {
            Some(s) => seen.push(s),
            None => break,
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert!(
        seen.contains(&(ServingStatus::NotServing as i32)),
        "health while stopping: {seen:?}"
    );
    assert!(server.terminate().success());
}

/// A run whose actors take the whole stop grace period (SIGSTOPped, they cannot act on
/// SIGTERM) does not hold up the API: other runs are answered meanwhile, each in a small
/// part of the wait.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn other_runs_are_answered_while_a_run_waits_out_its_stop_grace() {
    use strata_proto::v1::RunState;
    let data = tempfile::tempdir().unwrap();
    let server = start_server(&data);
    let mut c = RunsClient::connect(server.url.clone()).await.unwrap();
    let long = |name: &str| StartRunRequest {
        overrides: vec!["train.epochs=50".into(), "checkpoint.every=100".into()],
        ..start(name, 50)
    };
    let other = c.start_run(long("other")).await.unwrap().into_inner();
    let slow = c.start_run(long("slow")).await.unwrap().into_inner();
    let actors = pids(&slow, Role::Actor);
    assert_eq!(actors.len(), 2);
    for &a in &actors {
        signal("-STOP", a);
    }
    // Its learner killed before its first checkpoint: the run fails, and its stopped actors
    // are stopped, which takes the grace period.
    signal("-KILL", pids(&slow, Role::Learner)[0]);
    let began = std::time::Instant::now();
    let state = |r: &Run| RunState::try_from(r.state).unwrap();
    let mut slowest = Duration::ZERO;
    let mut failed_after = None;
    while began.elapsed() < Duration::from_secs(30) {
        let asked = std::time::Instant::now();
        let o = c
            .get_run(GetRunRequest { id: other.id })
            .await
            .unwrap()
            .into_inner();
        let all = listed(&mut c).await;
        slowest = slowest.max(asked.elapsed());
        assert_eq!(state(&o), RunState::Running, "{o:?}");
        let s = all.iter().find(|r| r.id == slow.id).unwrap();
        if state(s) == RunState::Failed {
            failed_after = Some(began.elapsed());
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let failed_after = failed_after.expect("the slow run never failed");
    eprintln!("slowest GetRun + ListRuns: {slowest:?}; the run failed after {failed_after:?}");
    assert!(
        failed_after >= Duration::from_secs(8),
        "its actors were not waited for: {failed_after:?}"
    );
    // Held up by the stop, one GetRun + ListRuns would take the whole grace period; answered
    // beside it, a small part of it (a bound relative to the wait, not to the machine).
    assert!(
        slowest * 8 < failed_after,
        "GetRun + ListRuns took {slowest:?} while the other run stopped in {failed_after:?}"
    );
    for &a in &actors {
        assert!(
            !std::path::Path::new(&format!("/proc/{a}")).exists(),
            "actor {a} left"
        );
    }
}
