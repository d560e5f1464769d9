//! The dashboard's JSON handlers: each one a `Runs` call or a read of the run directory.

use super::{ApiError, COOKIE, Dashboard};
use crate::server::RunFiles;
use axum::body::Bytes;
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::fmt::Write;
use std::path::PathBuf;
use strata_core::EpochMetrics;
use strata_core::metrics::COLUMNS;
use strata_core::run_dir::{CheckpointsDir, LayerDir};
use strata_proto::json::{role_name, run_json, state_name};
use strata_proto::v1::{self, runs_server::Runs};
use tonic::Request;

const INDEX: &str = include_str!("assets/index.html");
const SCRIPT: &str = include_str!("assets/app.js");
const STYLE: &str = include_str!("assets/style.css");
const DEFAULT_CONFIG: &str = include_str!("../../../configs/nav2d.toml");
/// The page loads nothing from anywhere else.
const POLICY: &str = "default-src 'self'; img-src 'self' data:; object-src 'none'; \
                      frame-ancestors 'none'";
/// The largest metrics.csv read at once.
pub(super) const MAX_METRICS_BYTES: u64 = 256 << 20;
/// Where a MuJoCo layer's per-skill frames are, under its figures.
const SKILL_FRAMES: &str = "skills";
/// The largest figure served.
const MAX_FIGURE_BYTES: u64 = 64 << 20;

pub(super) type Params = Query<HashMap<String, String>>;

/// A run id from the path.
pub(super) fn run_id(text: &str) -> Result<i64, ApiError> {
    text.parse::<i64>()
        .ok()
        .filter(|&id| id > 0)
        .ok_or_else(|| ApiError::invalid("run id", format!("{text:?} is not a run number")))
}

/// Refuses query parameters other than `known`, and reads one as a number.
pub(super) struct Known<'a>(pub(super) &'a HashMap<String, String>);

impl Known<'_> {
    pub(super) fn only(&self, known: &[&str]) -> Result<&Self, ApiError> {
        match self.0.keys().find(|k| !known.contains(&k.as_str())) {
            Some(k) => Err(ApiError::invalid(
                "query",
                format!("unknown parameter {k:?} (known: {})", known.join(", ")),
            )),
            None => Ok(self),
        }
    }

    pub(super) fn number<T: std::str::FromStr>(&self, key: &str) -> Result<Option<T>, ApiError> {
        self.0
            .get(key)
            .map(|v| {
                v.parse()
                    .map_err(|_| ApiError::invalid(key, format!("{v:?} is not a number")))
            })
            .transpose()
    }
}

/// A JSON body of type `T`, or a clear error naming what is wrong with it.
fn body<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    serde_json::from_slice(bytes).map_err(|e| ApiError::invalid("request body", e))
}

pub(super) fn ok(value: Value) -> Response {
    axum::Json(value).into_response()
}

pub async fn page() -> Response {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CONTENT_SECURITY_POLICY, POLICY),
        ],
        INDEX,
    )
        .into_response()
}

pub async fn asset(Path(name): Path<String>) -> Result<Response, ApiError> {
    let (kind, text) = match name.as_str() {
        "app.js" => ("text/javascript; charset=utf-8", SCRIPT),
        "style.css" => ("text/css; charset=utf-8", STYLE),
        _ => return Err(ApiError::not_found(format!("no asset {name:?}"))),
    };
    Ok(([(header::CONTENT_TYPE, kind)], text).into_response())
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Login {
    token: String,
}

/// The token as the cookie carries it: hex, since a token may hold `;` or `,`.
pub(super) fn cookie_value(token: &str) -> String {
    token.bytes().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// The token a cookie carries ([`cookie_value`]), if it is hex.
pub(super) fn from_cookie(value: &str) -> Option<String> {
    if !value.len().is_multiple_of(2) {
        return None;
    }
    let bytes = (0..value.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(value.get(i..i + 2)?, 16).ok())
        .collect::<Option<Vec<u8>>>()?;
    String::from_utf8(bytes).ok()
}

/// `{"token": ...}`: sets the cookie the page's later requests carry, if it is the token.
pub async fn login(State(d): State<Dashboard>, bytes: Bytes) -> Result<Response, ApiError> {
    let Login { token } = body(&bytes)?;
    let Some(expected) = &d.token else {
        return Ok(StatusCode::NO_CONTENT.into_response());
    };
    if !expected.matches(token.trim()) {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "UNAUTHENTICATED",
            "wrong token",
        ));
    }
    let cookie = format!(
        "{COOKIE}={}; HttpOnly; SameSite=Strict; Path=/",
        cookie_value(token.trim())
    );
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, cookie)]).into_response())
}

pub async fn default_config() -> Response {
    (
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        DEFAULT_CONFIG,
    )
        .into_response()
}

pub async fn list_runs(State(d): State<Dashboard>) -> Result<Response, ApiError> {
    let runs = d
        .coordinator
        .list_runs(Request::new(v1::ListRunsRequest { states: vec![] }))
        .await?
        .into_inner()
        .runs;
    Ok(ok(
        json!({"runs": runs.iter().map(run_json).collect::<Vec<_>>()}),
    ))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Start {
    name: String,
    config_toml: String,
    #[serde(default)]
    overrides: Vec<String>,
    #[serde(default)]
    actors: u32,
    #[serde(default)]
    from_run: i64,
    #[serde(default)]
    from_layers: u32,
}

pub async fn start_run(State(d): State<Dashboard>, bytes: Bytes) -> Result<Response, ApiError> {
    let s: Start = body(&bytes)?;
    let run = d
        .coordinator
        .start_run(Request::new(v1::StartRunRequest {
            name: s.name,
            config_toml: s.config_toml,
            overrides: s.overrides,
            actors: s.actors,
            from_run: s.from_run,
            from_layers: s.from_layers,
        }))
        .await?
        .into_inner();
    Ok((StatusCode::CREATED, axum::Json(run_json(&run))).into_response())
}

async fn run_message(d: &Dashboard, id: i64) -> Result<v1::Run, ApiError> {
    Ok(d.coordinator
        .get_run(Request::new(v1::GetRunRequest { id }))
        .await?
        .into_inner())
}

/// The run directory's files, read off the async threads.
pub(super) async fn files(d: &Dashboard, id: i64) -> Result<RunFiles, ApiError> {
    d.coordinator
        .run_files(id)
        .map_err(|e| d.coordinator.status(e).into())
}

/// A layer's figures (the file names present) and checkpoints (epoch and checksums).
fn layer_json(k: u32, dir: &LayerDir) -> Value {
    let figures_in = |folder: PathBuf| -> Vec<String> {
        std::fs::read_dir(folder)
            .map(|entries| {
                let mut names: Vec<String> = entries
                    .flatten()
                    .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                    .filter_map(|e| e.file_name().to_str().map(String::from))
                    .filter(|n| figure_kind(n).is_some())
                    .collect();
                names.sort();
                names
            })
            .unwrap_or_default()
    };
    let figures = figures_in(dir.figures());
    let skill_frames = figures_in(dir.figures().join(SKILL_FRAMES));
    let checkpoints = dir.checkpoints();
    let mut epochs: Vec<usize> = std::fs::read_dir(checkpoints.root())
        .map(|entries| {
            entries
                .flatten()
                .filter_map(|e| CheckpointsDir::epoch_of(e.file_name().to_str()?))
                .collect()
        })
        .unwrap_or_default();
    epochs.sort_unstable();
    let latest = checkpoints.latest_epoch().ok().flatten();
    let checkpoints: Vec<Value> = epochs
        .into_iter()
        .map(|epoch| {
            let sums =
                strata_core::fs::read_regular_text(&checkpoints.epoch(epoch).checksums(), 1 << 16)
                    .ok()
                    .and_then(|t| serde_json::from_str::<Value>(&t).ok())
                    .unwrap_or(Value::Null);
            json!({"epoch": epoch, "latest": latest == Some(epoch), "checksums": sums})
        })
        .collect();
    json!({"layer": k, "figures": figures, "skill_frames": skill_frames, "checkpoints": checkpoints})
}

fn skills_json(prior: strata_core::SkillPrior) -> Value {
    use strata_core::SkillPrior::*;
    let kind = match prior {
        Continuous { .. } => "continuous",
        Sphere { .. } => "sphere",
        Discrete { .. } => "discrete",
    };
    json!({"kind": kind, "dim": prior.input_dim()})
}

pub async fn get_run(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let run = run_message(&d, id).await?;
    let files = files(&d, id).await?;
    let RunFiles {
        config,
        dir,
        layers,
        ..
    } = files;
    // The explorer's sliders follow each layer's skill prior.
    let parsed = strata_core::Config::from_toml(&config, &[]).ok();
    let details = tokio::task::spawn_blocking(move || {
        let layers: Vec<Value> = (1..=layers)
            .map(|k| {
                let mut layer = layer_json(k, &dir.layer(k as usize, layers as usize));
                if let Some(c) = &parsed {
                    layer["skills"] = skills_json(c.layer(k as usize).skills.prior());
                }
                layer
            })
            .collect();
        let provenance = strata_core::fs::read_regular_text(&dir.provenance(), 1 << 20)
            .ok()
            .and_then(|t| serde_json::from_str::<Value>(&t).ok())
            .unwrap_or(Value::Null);
        (layers, provenance)
    })
    .await
    .map_err(ApiError::internal)?;
    let (layers, provenance) = details;
    Ok(ok(json!({
        "run": run_json(&run),
        "config": config,
        "layers": layers,
        "provenance": provenance,
    })))
}

pub async fn stop_run(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let run = d
        .coordinator
        .stop_run(Request::new(v1::StopRunRequest { id }))
        .await?
        .into_inner();
    Ok(ok(run_json(&run)))
}

pub async fn delete_run(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    d.coordinator
        .delete_run(Request::new(v1::DeleteRunRequest { id }))
        .await?;
    Ok(ok(json!({"id": id, "deleted": true})))
}

/// The events of run `id` after number `after`, as the page lists them.
pub(super) fn events_json(d: &Dashboard, id: i64, after: i64) -> Result<Vec<Value>, ApiError> {
    Ok(d.coordinator
        .events(id, after)
        .map_err(|e| d.coordinator.status(e))?
        .into_iter()
        .map(|(number, e)| {
            json!({"number": number, "at": e.at, "kind": e.kind.as_str(), "detail": e.detail})
        })
        .collect())
}

pub async fn events(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
    Query(q): Params,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let after = Known(&q).only(&["after"])?.number::<i64>("after")?;
    Ok(ok(
        json!({"events": events_json(&d, id, after.unwrap_or(0))?}),
    ))
}

pub async fn logs(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
    Query(q): Params,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let query = Known(&q);
    query.only(&["role", "tail"])?;
    let role = match q.get("role").map(String::as_str) {
        None | Some("") => v1::Role::Unspecified,
        Some("learner") => v1::Role::Learner,
        Some("actor") => v1::Role::Actor,
        Some(other) => {
            return Err(ApiError::invalid(
                "role",
                format!("{other:?} is neither learner nor actor"),
            ));
        }
    };
    let tail = query.number::<u64>("tail")?.unwrap_or(0);
    let logs = d
        .coordinator
        .get_logs(Request::new(v1::GetLogsRequest {
            id,
            role: role as i32,
            tail_bytes: tail,
        }))
        .await?
        .into_inner()
        .logs;
    let logs: Vec<Value> = logs
        .iter()
        .map(|l| json!({"role": role_name(l.role), "slot": l.slot, "path": l.path, "text": l.text}))
        .collect();
    Ok(ok(json!({"logs": logs})))
}

/// Layer `layer` of a run (its current one when absent), or NOT_FOUND naming the layers
/// it has.
pub(super) fn layer_of(
    id: i64,
    files: &RunFiles,
    layer: Option<u32>,
) -> Result<(u32, LayerDir), ApiError> {
    let k = layer.unwrap_or(files.layer.max(1));
    if k == 0 || k > files.layers {
        return Err(ApiError::not_found(format!(
            "run {id} has {} layer{}: there is no layer {k}",
            files.layers,
            if files.layers == 1 { "" } else { "s" }
        )));
    }
    Ok((k, files.dir.layer(k as usize, files.layers as usize)))
}

/// The rows of a metrics.csv from byte `offset` on, up to its last whole line, and the
/// offset after them. A missing file has no rows yet.
pub(super) fn read_metrics(
    path: &std::path::Path,
    offset: u64,
) -> std::io::Result<(Vec<EpochMetrics>, u64)> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((vec![], offset)),
        Err(e) => return Err(e),
    };
    let len = file.metadata()?.len();
    // A file that shrank was written anew (a resumed layer rewrites its rows): read it all.
    let offset = if len < offset { 0 } else { offset };
    file.seek(SeekFrom::Start(offset))?;
    let mut bytes = Vec::new();
    file.take(MAX_METRICS_BYTES).read_to_end(&mut bytes)?;
    let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let rows = String::from_utf8_lossy(&bytes[..whole])
        .lines()
        .filter_map(EpochMetrics::from_csv_row)
        .collect();
    Ok((rows, offset + whole as u64))
}

/// Rows as columns, `{"epoch": [...], "log_q": [...], ...}` (an absent value is null).
pub(super) fn columns(rows: &[EpochMetrics]) -> Value {
    let rows: Vec<Value> = rows
        .iter()
        .filter_map(|r| serde_json::to_value(r).ok())
        .collect();
    let map = COLUMNS
        .iter()
        .map(|&c| {
            let values: Vec<Value> = rows
                .iter()
                .map(|r| r.get(c).cloned().unwrap_or(Value::Null))
                .collect();
            (c.to_string(), Value::Array(values))
        })
        .collect();
    Value::Object(map)
}

pub async fn metrics(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
    Query(q): Params,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let query = Known(&q);
    query.only(&["layer", "after"])?;
    let layer = query.number::<u32>("layer")?;
    let after = query.number::<u64>("after")?;
    let files = files(&d, id).await?;
    let (k, dir) = layer_of(id, &files, layer)?;
    let path = dir.metrics();
    let rows = tokio::task::spawn_blocking(move || read_metrics(&path, 0))
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)?
        .0;
    let rows: Vec<EpochMetrics> = rows
        .into_iter()
        .filter(|r| after.is_none_or(|a| r.epoch as u64 > a))
        .collect();
    Ok(ok(
        json!({"layer": k, "rows": rows.len(), "columns": columns(&rows)}),
    ))
}

/// The content type of a figure the dashboard serves, by its name's ending.
fn figure_kind(name: &str) -> Option<&'static str> {
    let (stem, ext) = name.rsplit_once('.')?;
    let plain = !stem.is_empty()
        && stem
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    let kind = match ext {
        "png" => "image/png",
        "webp" => "image/webp",
        "gif" => "image/gif",
        "svg" => "image/svg+xml",
        _ => return None,
    };
    plain.then_some(kind)
}

pub async fn figure(
    State(d): State<Dashboard>,
    Path((id, layer, name)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    figure_file(&d, &id, &layer, None, name).await
}

/// One skill's rendered frames (`figures/skills/`), written for MuJoCo runs.
pub async fn skill_frames(
    State(d): State<Dashboard>,
    Path((id, layer, name)): Path<(String, String, String)>,
) -> Result<Response, ApiError> {
    figure_file(&d, &id, &layer, Some(SKILL_FRAMES), name).await
}

async fn figure_file(
    d: &Dashboard,
    id: &str,
    layer: &str,
    sub: Option<&str>,
    name: String,
) -> Result<Response, ApiError> {
    let id = run_id(id)?;
    let layer = layer
        .parse::<u32>()
        .map_err(|_| ApiError::invalid("layer", format!("{layer:?} is not a number")))?;
    // Only plain names: nothing outside the figures directory.
    let kind = figure_kind(&name).ok_or_else(|| {
        ApiError::invalid("figure", format!("{name:?} is not a figure's file name"))
    })?;
    let files = files(d, id).await?;
    let (k, dir) = layer_of(id, &files, Some(layer))?;
    let folder = match sub {
        Some(sub) => dir.figures().join(sub),
        None => dir.figures(),
    };
    let path: PathBuf = folder.join(&name);
    let bytes =
        tokio::task::spawn_blocking(move || strata_core::fs::read_regular(&path, MAX_FIGURE_BYTES))
            .await
            .map_err(ApiError::internal)?
            .map_err(|_| ApiError::not_found(format!("run {id} layer {k} has no figure {name}")))?;
    Ok((
        [
            (header::CONTENT_TYPE, kind),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        bytes,
    )
        .into_response())
}

/// `/metrics`: runs by state and each live run's rates (from the registry), then the
/// counters.
pub async fn prometheus(State(d): State<Dashboard>) -> Result<Response, ApiError> {
    use crate::telemetry::escape;
    let runs = d
        .coordinator
        .list_runs(Request::new(v1::ListRunsRequest { states: vec![] }))
        .await?
        .into_inner()
        .runs;
    let mut out = String::from(
        "# HELP strata_runs Runs in the registry by state.\n# TYPE strata_runs gauge\n",
    );
    for state in [
        v1::RunState::Pending,
        v1::RunState::Running,
        v1::RunState::Stopping,
        v1::RunState::Stopped,
        v1::RunState::Succeeded,
        v1::RunState::Failed,
    ] {
        let n = runs.iter().filter(|r| r.state == state as i32).count();
        let _ = writeln!(
            out,
            "strata_runs{{state=\"{}\"}} {n}",
            state_name(state as i32)
        );
    }
    let live: Vec<&v1::Run> = runs
        .iter()
        .filter(|r| r.state == v1::RunState::Running as i32)
        .collect();
    for (metric, help, value) in [
        (
            "strata_run_transitions_per_second",
            "Environment steps per second of a running run's last epoch.",
            (|r: &v1::Run| r.env_steps_per_s) as fn(&v1::Run) -> f64,
        ),
        (
            "strata_run_sac_updates_per_second",
            "SAC updates per second of a running run's last epoch.",
            |r: &v1::Run| r.updates_per_s,
        ),
        (
            "strata_run_epoch",
            "The epoch a running run's current layer has reached.",
            |r: &v1::Run| r.epoch as f64,
        ),
    ] {
        let _ = writeln!(out, "# HELP {metric} {help}\n# TYPE {metric} gauge");
        for r in &live {
            let _ = writeln!(
                out,
                "{metric}{{run=\"{}\",name=\"{}\",layer=\"{}\"}} {}",
                r.id,
                escape(&r.name),
                r.layer,
                value(r)
            );
        }
    }
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        d.telemetry.render(&out),
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cookie_carries_any_token_and_reads_back() {
        for token in ["plain", "a;b,c=d\"e", "~!@#$%^&*()"] {
            let v = cookie_value(token);
            assert!(v.bytes().all(|b| b.is_ascii_hexdigit()), "{v}");
            assert_eq!(from_cookie(&v).as_deref(), Some(token));
        }
        assert_eq!(from_cookie("abc"), None);
        assert_eq!(from_cookie("zz"), None);
    }

    #[test]
    fn figure_names_are_plain_files_of_an_image_kind() {
        assert_eq!(figure_kind("skills.png"), Some("image/png"));
        assert_eq!(figure_kind("skill-3_frames.webp"), Some("image/webp"));
        for bad in [
            "../state.json",
            "..png",
            ".png",
            "a/b.png",
            "x.toml",
            "a b.png",
            "png",
        ] {
            assert_eq!(figure_kind(bad), None, "{bad}");
        }
    }

    #[test]
    fn metrics_rows_are_read_to_the_last_whole_line_and_then_onwards() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let row = |epoch| {
            EpochMetrics {
                epoch,
                env_steps: epoch as u64 * 100,
                coverage: (epoch % 2 == 0).then_some(epoch),
                ..Default::default()
            }
            .to_csv_row()
        };
        let half = row(3);
        let text = format!(
            "{}\n{}\n{}\n{}",
            EpochMetrics::csv_header(),
            row(1),
            row(2),
            &half[..10]
        );
        std::fs::write(&path, &text).unwrap();
        let (rows, offset) = read_metrics(&path, 0).unwrap();
        assert_eq!(rows.iter().map(|r| r.epoch).collect::<Vec<_>>(), [1, 2]);
        std::fs::write(&path, format!("{}{}\n", &text[..offset as usize], half)).unwrap();
        let (more, _) = read_metrics(&path, offset).unwrap();
        assert_eq!(more.iter().map(|r| r.epoch).collect::<Vec<_>>(), [3]);
        let cols = columns(&rows);
        assert_eq!(cols["env_steps"], json!([100, 200]));
        assert_eq!(cols["coverage"], json!([null, 2]));
        assert_eq!(cols.as_object().unwrap().len(), COLUMNS.len());
        let (none, at) = read_metrics(&dir.path().join("absent.csv"), 7).unwrap();
        assert!(none.is_empty() && at == 7);
    }
}
