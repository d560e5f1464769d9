//! The skill explorer's rollouts: `GET /api/runs/ID/rollout?layer=K&z=a,b&start=..&frames=N`
//! rolls one frozen skill out through the [`Explorer`](crate::explore::Explorer) and answers
//! its path, with rendered frames as PNG data URLs for MuJoCo runs.

use super::api::{Known, Params, files, layer_of, ok, run_id};
use super::{ApiError, Dashboard};
use crate::explore::{ExploreError, RolloutRequest};
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::Response;
use base64::Engine;
use serde_json::Value;

/// The most frames one rollout renders (a Fetch skill has 50 base steps).
const MAX_FRAMES: usize = 64;
/// The frames' size: small enough to render in software in well under a second each.
const FRAME_SIZE: (u32, u32) = (320, 240);

/// Comma-separated finite numbers, as `z` and `start` take them.
fn numbers(key: &str, text: &str) -> Result<Vec<f64>, ApiError> {
    text.split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| ApiError::invalid(key, format!("{v:?} is not a finite number")))
        })
        .collect()
}

pub async fn rollout(
    State(d): State<Dashboard>,
    Path(id): Path<String>,
    params: Params,
) -> Result<Response, ApiError> {
    let id = run_id(&id)?;
    let query = Known(&params);
    query.only(&["layer", "z", "start", "frames"])?;
    let z = params.get("z").ok_or_else(|| {
        ApiError::invalid("z", "missing: give the skill as comma-separated numbers")
    })?;
    let z = numbers("z", z)?;
    let start = params
        .get("start")
        .map(|s| numbers("start", s))
        .transpose()?;
    let layer = query.number::<u32>("layer")?;
    let frames = query.number::<usize>("frames")?.unwrap_or(0);
    if frames > MAX_FRAMES {
        return Err(ApiError::invalid(
            "frames",
            format!("{frames} is more than {MAX_FRAMES}"),
        ));
    }
    let explorer = d.explorer.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_IMPLEMENTED,
            "UNIMPLEMENTED",
            "this coordinator has no skill explorer (its binary does not link the environments)",
        )
    })?;
    // Before the run is looked up: a busy explorer answers at once, whatever was asked.
    let permit = d.rollouts.clone().try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "RESOURCE_EXHAUSTED",
            "another rollout is running; try again when it has ended",
        )
    })?;
    let files = files(&d, id).await?;
    let layer = match layer {
        Some(k) => Some(layer_of(id, &files, Some(k))?.0 as usize),
        None => None,
    };
    let request = RolloutRequest {
        layer,
        z,
        start,
        frames,
        size: FRAME_SIZE,
    };
    let dir = files.dir.root().to_path_buf();
    let rollout = tokio::task::spawn_blocking(move || {
        let _one_at_a_time = permit;
        explorer.rollout(&dir, &request)
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(|e| match e {
        ExploreError::Invalid(m) => ApiError::invalid("rollout", m),
        ExploreError::NotFound(m) => ApiError::not_found(m),
        ExploreError::Failed(m) => ApiError::internal(m),
    })?;
    let mut json = serde_json::to_value(&rollout).map_err(ApiError::internal)?;
    let engine = base64::engine::general_purpose::STANDARD;
    json["frames"] = rollout
        .frames
        .iter()
        .map(|png| Value::String(format!("data:image/png;base64,{}", engine.encode(png))))
        .collect();
    Ok(ok(json))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data_dir::DataDir;
    use crate::explore::Rollout;
    use crate::server::{Binaries, Coordinator, Limits, Settings};
    use axum::body::Body;
    use std::sync::Arc;
    use tower::Service;

    /// Never reached while another rollout holds the explorer.
    struct NoRuns;

    impl crate::explore::Explorer for NoRuns {
        fn rollout(
            &self,
            _: &std::path::Path,
            _: &RolloutRequest,
        ) -> Result<Rollout, ExploreError> {
            Err(ExploreError::NotFound("no runs here".into()))
        }
    }

    async fn status_of(router: &mut axum::Router, path: &str) -> (StatusCode, String) {
        let request = axum::http::Request::get(path).body(Body::empty()).unwrap();
        let response = router.call(request).await.unwrap();
        let status = response.status();
        let body = axum::body::to_bytes(response.into_body(), 1 << 16)
            .await
            .unwrap();
        (status, String::from_utf8_lossy(&body).into_owned())
    }

    #[tokio::test]
    async fn a_second_rollout_while_one_runs_is_told_to_come_back() {
        let tmp = tempfile::tempdir().unwrap();
        let coordinator = Coordinator::new(Settings {
            data_dir: DataDir::new(tmp.path()),
            bins: Binaries {
                learner: "strata-learner".into(),
                actor: "strata-actor".into(),
            },
            url: "http://127.0.0.1:1".into(),
            client_env: Vec::new(),
            default_actors: 1,
            limits: Limits::default(),
            workers: false,
        })
        .unwrap();
        let dashboard = Dashboard::new(coordinator, None).with_explorer(Some(Arc::new(NoRuns)));
        let running = dashboard.rollouts.clone().try_acquire_owned().unwrap();
        let mut router = dashboard.router();
        let path = "/api/runs/1/rollout?z=0.5,0.5";
        let (status, body) = status_of(&mut router, path).await;
        assert_eq!(status, StatusCode::TOO_MANY_REQUESTS, "{body}");
        assert!(body.contains("another rollout is running"), "{body}");
        drop(running);
        let (status, body) = status_of(&mut router, path).await;
        assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
        assert!(body.contains("run 1 not found"), "{body}");
    }
}
