//! `GET /api/runs/ID/stream`: server-sent events that follow a run. `run` carries the run
//! (as `GET /api/runs/ID` does) whenever it changes, `event` each new registry event,
//! `metrics` the new rows of a layer's metrics.csv (`{"layer", "rows", "columns"}`; the
//! first ones hold every row so far), and `end` closes the stream once the run has ended
//! and nothing more came. `error` says why it stopped early.

use super::api::{columns, events_json, read_metrics, run_id};
use super::{ApiError, Dashboard};
use axum::extract::{Path, State};
use axum::response::IntoResponse;
use axum::response::sse::{Event, KeepAlive, Sse};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::convert::Infallible;
use std::time::Duration;
use strata_proto::json::run_json;
use strata_proto::v1::{self, runs_server::Runs};
use tokio::sync::mpsc::Sender;
use tokio_stream::wrappers::ReceiverStream;

/// How often the stream looks for news.
const POLL: Duration = Duration::from_millis(500);

pub async fn stream(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
) -> Result<impl IntoResponse, ApiError> {
    let id = run_id(&id)?;
    // An unknown run is refused here, before the stream opens.
    d.coordinator
        .get_run(tonic::Request::new(v1::GetRunRequest { id }))
        .await?;
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    tokio::spawn(follow(d, id, tx));
    Ok(Sse::new(ReceiverStream::new(rx)).keep_alive(KeepAlive::default()))
}

/// Sends `data` as an event named `name`; false once the page has gone.
async fn send(tx: &Sender<Result<Event, Infallible>>, name: &str, data: &Value) -> bool {
    let event = Event::default().event(name).data(data.to_string());
    tx.send(Ok(event)).await.is_ok()
}

async fn follow(d: Dashboard, id: i64, tx: Sender<Result<Event, Infallible>>) {
    let mut last_run = Value::Null;
    let mut after_event = 0;
    // Bytes of each layer's metrics.csv already sent.
    let mut offsets: HashMap<u32, u64> = HashMap::new();
    loop {
        let run = match d
            .coordinator
            .get_run(tonic::Request::new(v1::GetRunRequest { id }))
            .await
        {
            Ok(r) => r.into_inner(),
            Err(e) => {
                let _ = send(&tx, "error", &json!({"message": e.message()})).await;
                return;
            }
        };
        let mut news = false;
        let now = run_json(&run);
        if now != last_run {
            if !send(&tx, "run", &now).await {
                return;
            }
            last_run = now;
            news = true;
        }
        let events = events_json(&d, id, after_event).unwrap_or_default();
        for e in events {
            after_event = e["number"].as_i64().unwrap_or(after_event);
            if !send(&tx, "event", &e).await {
                return;
            }
            news = true;
        }
        if let Ok(files) = d.coordinator.run_files(id) {
            for k in 1..=files.layer.clamp(1, files.layers) {
                let path = files.dir.layer(k as usize, files.layers as usize).metrics();
                let from = offsets.get(&k).copied().unwrap_or(0);
                let read = tokio::task::spawn_blocking(move || read_metrics(&path, from)).await;
                let Ok(Ok((rows, offset))) = read else {
                    continue;
                };
                offsets.insert(k, offset);
                if rows.is_empty() {
                    continue;
                }
                let data = json!({"layer": k, "rows": rows.len(), "columns": columns(&rows)});
                if !send(&tx, "metrics", &data).await {
                    return;
                }
                news = true;
            }
        }
        let over = v1::RunState::try_from(run.state).is_ok_and(|s| {
            matches!(
                s,
                v1::RunState::Stopped | v1::RunState::Succeeded | v1::RunState::Failed
            )
        });
        if over && !news {
            let _ = send(&tx, "end", &json!({"state": last_run["state"]})).await;
            return;
        }
        tokio::time::sleep(POLL).await;
    }
}
