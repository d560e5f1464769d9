//! End-to-end tests of `strata-coordinator` at the gRPC level: a real server on loopback,
//! real gRPC calls (the `strata run` CLI on top of it is tested in `cli.rs`).

mod common;

use common::Coordinator;
use strata_proto::v1::members_client::MembersClient;
use strata_proto::v1::runs_client::RunsClient;
use strata_proto::v1::{
    FetchWeightsRequest, GetLogsRequest, GetRunRequest, HeartbeatRequest, ListRunsRequest,
    RegisterRequest, Role, Run, StartRunRequest, StopRunRequest, WatchRunRequest,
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
    };
    let e = members.register(who).await.unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    let e = members
        .fetch_weights(FetchWeightsRequest {
            run_id: 42,
            layer: 0,
            frozen: false,
        })
        .await
        .unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 not found")
    );
    let e = members
        .fetch_weights(FetchWeightsRequest {
            run_id: 42,
            layer: 1,
            frozen: true,
        })
        .await
        .unwrap_err();
    assert_eq!(
        (e.code(), e.message()),
        (Code::NotFound, "run 42 has no frozen layer 1")
    );
    let e = c
        .list_runs(ListRunsRequest { states: vec![77] })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(
        c.list_runs(ListRunsRequest::default())
            .await
            .unwrap()
            .into_inner()
            .runs
            .is_empty(),
        "nothing was registered"
    );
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
    let mut reflection = ServerReflectionClient::new(channel);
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
}
