//! The dashboard over real HTTP on loopback: a coordinator started with `--http`, runs
//! started, followed (server-sent events), stopped and deleted through the JSON API, bad
//! requests refused without changing anything, the token, and `/metrics` read by a
//! Prometheus text-format parser.

mod common;

use common::Coordinator;
use common::http::{self, Reply};
use serde_json::{Value, json};
use std::time::Duration;

const STRATA: &str = env!("CARGO_BIN_EXE_strata");

fn dashboard(flags: &[&str]) -> (tempfile::TempDir, Coordinator, String) {
    let data = tempfile::tempdir().unwrap();
    let mut all = vec!["--http", "127.0.0.1:0"];
    all.extend_from_slice(flags);
    let c = Coordinator::start_with(STRATA, data.path(), "127.0.0.1:0", &all);
    let addr = c.http.clone().expect("the dashboard's address");
    (data, c, addr)
}

fn assert_error(reply: &Reply, status: u16, code: &str, names: &str) {
    assert_eq!(reply.status, status, "{}", reply.text());
    let body = reply.json();
    assert_eq!(body["error"]["code"], code, "{body}");
    let message = body["error"]["message"].as_str().unwrap_or_default();
    assert!(message.contains(names), "{message:?} should name {names:?}");
}

fn start(addr: &str, name: &str, overrides: &[&str]) -> Value {
    let config = http::get(addr, "/api/configs/default").text();
    let reply = http::post_json(
        addr,
        "/api/runs",
        &json!({"name": name, "config_toml": config, "overrides": overrides, "actors": 1}),
    );
    assert_eq!(reply.status, 201, "{}", reply.text());
    reply.json()
}

fn run(addr: &str, id: u64) -> Value {
    let reply = http::get(addr, &format!("/api/runs/{id}"));
    assert_eq!(reply.status, 200, "{}", reply.text());
    reply.json()
}

fn wait_for(addr: &str, id: u64, what: &str, done: impl Fn(&Value) -> bool) -> Value {
    common::wait_for(
        &format!("run {id} {what}"),
        Duration::from_secs(300),
        Duration::from_millis(200),
        || run(addr, id),
        |r| done(&r["run"]),
    )
}

/// The value of the sample `name` whose labels include `labels`.
fn sample(scrape: &prometheus_parse::Scrape, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    scrape
        .samples
        .iter()
        .find(|s| s.metric == name && labels.iter().all(|(k, v)| s.labels.get(k) == Some(*v)))
        .map(|s| match s.value {
            prometheus_parse::Value::Counter(v)
            | prometheus_parse::Value::Gauge(v)
            | prometheus_parse::Value::Untyped(v) => v,
            _ => f64::NAN,
        })
}

fn scrape(addr: &str) -> prometheus_parse::Scrape {
    let reply = http::get(addr, "/metrics");
    assert_eq!(reply.status, 200, "{}", reply.text());
    assert!(
        reply
            .header("content-type")
            .is_some_and(|t| t.starts_with("text/plain; version=0.0.4")),
        "{:?}",
        reply.headers
    );
    let text = reply.text();
    prometheus_parse::Scrape::parse(text.lines().map(|l| Ok(l.to_string())))
        .unwrap_or_else(|e| panic!("not the text format ({e}):\n{text}"))
}

#[test]
fn a_run_is_started_followed_stopped_and_deleted_over_http() {
    let (_data, c, addr) = dashboard(&[]);

    let page = http::get(&addr, "/");
    assert_eq!(page.status, 200);
    assert!(page.text().contains("/static/app.js"));
    assert!(
        page.header("content-security-policy")
            .is_some_and(|p| p.contains("default-src 'self'")),
        "the page loads nothing from elsewhere: {:?}",
        page.headers
    );
    assert_eq!(http::get(&addr, "/static/app.js").status, 200);
    assert_eq!(http::get(&addr, "/api/runs").json(), json!({"runs": []}));

    // A short run, followed to its end over server-sent events.
    let first = start(&addr, "short", &["train.epochs=3", "checkpoint.every=1"]);
    let id = first["id"].as_u64().unwrap();
    let mut stream = http::events(&addr, &format!("/api/runs/{id}/stream"));
    assert_eq!(stream.status, 200);
    let (mut rows, mut states, mut kinds) = (0, Vec::new(), Vec::new());
    let mut epochs = Vec::new();
    for (name, data) in stream.by_ref() {
        let v: Value = serde_json::from_str(&data).unwrap();
        match name.as_str() {
            "run" => states.push(v["state"].as_str().unwrap().to_string()),
            "metrics" => {
                assert_eq!(v["layer"], 1);
                rows += v["rows"].as_u64().unwrap();
                epochs.extend(v["columns"]["epoch"].as_array().unwrap().clone());
            }
            "event" => kinds.push(v["kind"].as_str().unwrap().to_string()),
            "end" => break,
            other => panic!("unexpected event {other}: {data}"),
        }
    }
    assert_eq!(rows, 3, "every epoch's row once");
    assert_eq!(epochs, [json!(1), json!(2), json!(3)]);
    assert_eq!(
        states.last().map(String::as_str),
        Some("SUCCEEDED"),
        "{states:?}"
    );
    assert!(kinds.iter().any(|k| k == "epoch"), "{kinds:?}");

    let detail = run(&addr, id);
    assert!(detail["config"].as_str().unwrap().contains("[sac]"));
    let layer = &detail["layers"][0];
    assert_eq!(layer["layer"], 1);
    assert!(
        layer["checkpoints"]
            .as_array()
            .unwrap()
            .iter()
            .any(|c| c["latest"] == true && c["checksums"]["tensors.safetensors"].is_string()),
        "{layer}"
    );
    let figure = layer["figures"][0].as_str().expect("a figure").to_string();
    let png = http::get(&addr, &format!("/api/runs/{id}/layers/1/figures/{figure}"));
    assert_eq!(png.status, 200);
    assert!(png.body.starts_with(b"\x89PNG"), "{figure} is a PNG");
    let metrics = http::get(&addr, &format!("/api/runs/{id}/metrics?layer=1&after=1")).json();
    assert_eq!(metrics["rows"], 2);
    assert_eq!(metrics["columns"]["epoch"], json!([2, 3]));
    assert_eq!(metrics["columns"]["env_steps"].as_array().unwrap().len(), 2);

    // The skill explorer: the frozen layer's skill from the evaluation start, the path
    // `strata eval rollout` prints for the same z; another z, another path.
    assert_eq!(layer["skills"], json!({"kind": "continuous", "dim": 2}));
    let out_dir = common::run_dir(&c.data, &detail["run"])
        .root()
        .display()
        .to_string();
    let explore = |z: &str| {
        http::get(
            &addr,
            &format!("/api/runs/{id}/rollout?layer=1&z={z}&frames=4"),
        )
    };
    let a = explore("0.8,-0.6");
    assert_eq!(a.status, 200, "{}", a.text());
    let a = a.json();
    let cli = std::process::Command::new(STRATA)
        .args([
            "eval", "rollout", &out_dir, "--layer", "1", "--z", "0.8,-0.6", "--json",
        ])
        .output()
        .unwrap();
    assert!(
        cli.status.success(),
        "{}",
        String::from_utf8_lossy(&cli.stderr)
    );
    let cli: Value = serde_json::from_slice(&cli.stdout).unwrap();
    for key in ["layer", "z", "start", "part", "path"] {
        assert_eq!(a[key], cli[key], "{key}");
    }
    assert_eq!(a["frames"], json!([]), "nav2d has no frames to render");
    let b = explore("-0.8,0.6").json();
    assert_eq!(b["start"], a["start"]);
    assert_ne!(b["path"], a["path"]);

    // Bad requests: clear errors, nothing changed.
    let runs_before = http::get(&addr, "/api/runs").json();
    for (query, status, code, names) in [
        (
            "layer=1&z=0.5,abc",
            400,
            "INVALID_ARGUMENT",
            "\"abc\" is not a finite number",
        ),
        (
            "layer=1&z=0.5,NaN",
            400,
            "INVALID_ARGUMENT",
            "not a finite number",
        ),
        ("layer=1&z=0.5", 400, "INVALID_ARGUMENT", "z has 1 values"),
        ("layer=1&z=0.5,1.5", 400, "INVALID_ARGUMENT", "[-1, 1]"),
        ("layer=1", 400, "INVALID_ARGUMENT", "z: missing"),
        ("layer=2&z=0.5,0.5", 404, "NOT_FOUND", "no layer 2"),
        (
            "layer=1&z=0.5,0.5&start=1",
            400,
            "INVALID_ARGUMENT",
            "start state must be 2",
        ),
        (
            "layer=1&z=0.5,0.5&frames=1000",
            400,
            "INVALID_ARGUMENT",
            "frames",
        ),
        ("layer=1&zz=1", 400, "INVALID_ARGUMENT", "zz"),
    ] {
        assert_error(
            &http::get(&addr, &format!("/api/runs/{id}/rollout?{query}")),
            status,
            code,
            names,
        );
    }
    assert_error(
        &http::get(&addr, "/api/runs/999/rollout?z=0.5,0.5"),
        404,
        "NOT_FOUND",
        "999",
    );
    assert_error(
        &http::get(&addr, &format!("/api/runs/{id}/metrics?layer=2")),
        404,
        "NOT_FOUND",
        "no layer 2",
    );
    assert_error(
        &http::get(&addr, &format!("/api/runs/{id}/metrics?lyer=1")),
        400,
        "INVALID_ARGUMENT",
        "lyer",
    );
    assert_error(&http::get(&addr, "/api/runs/999"), 404, "NOT_FOUND", "999");
    assert_error(
        &http::get(&addr, "/api/runs/abc"),
        400,
        "INVALID_ARGUMENT",
        "abc",
    );
    assert_error(
        &http::get(
            &addr,
            &format!("/api/runs/{id}/layers/1/figures/..%2Fconfig.toml"),
        ),
        400,
        "INVALID_ARGUMENT",
        "figure",
    );
    assert_error(
        &http::post_json(
            &addr,
            "/api/runs",
            &json!({"name": "x", "config_toml": "", "colour": 1}),
        ),
        400,
        "INVALID_ARGUMENT",
        "colour",
    );
    assert_error(
        &http::post_json(
            &addr,
            "/api/runs",
            &json!({"name": "x", "config_toml": "[sac]\nlearning_rate = 1\n"}),
        ),
        400,
        "INVALID_ARGUMENT",
        "learning_rate",
    );
    assert_error(
        &http::request(&addr, "POST", "/api/runs", &[], Some(b"{not json")),
        400,
        "INVALID_ARGUMENT",
        "request body",
    );
    assert_error(
        &http::get(&addr, "/api/nowhere"),
        404,
        "NOT_FOUND",
        "/api/nowhere",
    );
    assert_eq!(http::get(&addr, "/api/runs").json(), runs_before);

    // A long run stopped from the API ends STOPPED with its checkpoint; a live run cannot be
    // deleted, an ended one can.
    let long = start(&addr, "long", &["train.epochs=1000", "checkpoint.every=1"]);
    let long_id = long["id"].as_u64().unwrap();
    wait_for(&addr, long_id, "ran an epoch", |r| {
        r["state"] == "RUNNING" && r["epoch"].as_u64() >= Some(1)
    });
    assert_error(
        &http::request(&addr, "DELETE", &format!("/api/runs/{long_id}"), &[], None),
        409,
        "FAILED_PRECONDITION",
        "",
    );
    let stopped = http::post_json(&addr, &format!("/api/runs/{long_id}/stop"), &json!(null));
    assert_eq!(stopped.status, 200, "{}", stopped.text());
    let ended = wait_for(&addr, long_id, "stopped", |r| r["state"] == "STOPPED");
    assert!(!ended["run"]["last_checkpoint"].as_str().unwrap().is_empty());

    // gRPC calls and dashboard requests are counted.
    let before = scrape(&addr);
    let list = "/strata.v1.Runs/ListRuns";
    let calls = |s: &prometheus_parse::Scrape| {
        sample(
            s,
            "strata_rpc_requests_total",
            &[("method", list), ("code", "OK")],
        )
        .unwrap_or(0.0)
    };
    for _ in 0..3 {
        common::strata_run_json(&c.url, &["list"]);
    }
    let missing = common::strata_run(&c.url, &["status", "12345"]);
    assert!(!missing.status.success());
    let after = scrape(&addr);
    assert_eq!(calls(&after) - calls(&before), 3.0);
    assert!(
        sample(
            &after,
            "strata_rpc_requests_total",
            &[("method", "/strata.v1.Runs/GetRun"), ("code", "NOT_FOUND")]
        )
        .is_some_and(|n| n >= 1.0)
    );
    assert_eq!(
        sample(&after, "strata_runs", &[("state", "SUCCEEDED")]),
        Some(1.0)
    );
    assert_eq!(
        sample(&after, "strata_runs", &[("state", "STOPPED")]),
        Some(1.0)
    );
    assert!(
        sample(
            &after,
            "strata_http_requests_total",
            &[("route", "/api/runs/:id"), ("status", "404")]
        )
        .is_some_and(|n| n >= 1.0)
    );
    assert!(
        after
            .samples
            .iter()
            .any(|s| s.metric == "strata_rpc_duration_seconds"),
        "the latency histogram"
    );

    let deleted = http::request(&addr, "DELETE", &format!("/api/runs/{long_id}"), &[], None);
    assert_eq!(deleted.json(), json!({"id": long_id, "deleted": true}));
    let left: Vec<u64> = http::get(&addr, "/api/runs").json()["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["id"].as_u64().unwrap())
        .collect();
    assert_eq!(left, [id]);
}

#[test]
fn with_a_token_only_the_page_and_the_login_are_open() {
    let dir = tempfile::tempdir().unwrap();
    let token = "s3cret;with,odd=chars";
    let file = dir.path().join("token");
    std::fs::write(&file, token).unwrap();
    let (_data, _c, addr) = dashboard(&["--token-file", file.to_str().unwrap()]);

    assert_eq!(http::get(&addr, "/").status, 200);
    assert_eq!(http::get(&addr, "/static/app.js").status, 200);
    for path in [
        "/api/runs",
        "/metrics",
        "/api/runs/1/stream",
        "/api/runs/1/rollout?z=0.5,0.5",
    ] {
        assert_error(&http::get(&addr, path), 401, "UNAUTHENTICATED", "token");
    }
    let bearer = format!("Bearer {token}");
    let with = http::request(
        &addr,
        "GET",
        "/api/runs",
        &[("Authorization", &bearer)],
        None,
    );
    assert_eq!(with.status, 200, "{}", with.text());
    let wrong = http::request(
        &addr,
        "GET",
        "/api/runs",
        &[("Authorization", "Bearer nope")],
        None,
    );
    assert_eq!(wrong.status, 401);

    assert_error(
        &http::post_json(&addr, "/api/login", &json!({"token": "nope"})),
        401,
        "UNAUTHENTICATED",
        "wrong token",
    );
    let login = http::post_json(&addr, "/api/login", &json!({"token": token}));
    assert_eq!(login.status, 204, "{}", login.text());
    let cookie = login.header("set-cookie").expect("a cookie").to_string();
    assert!(
        cookie.contains("HttpOnly") && cookie.contains("SameSite=Strict"),
        "{cookie}"
    );
    let pair = cookie.split(';').next().unwrap();
    let with_cookie = http::request(&addr, "GET", "/metrics", &[("Cookie", pair)], None);
    assert_eq!(with_cookie.status, 200, "{}", with_cookie.text());
}
