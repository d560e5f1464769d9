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
    let files = files(&d, id).await?;
    let layer = match layer {
        Some(k) => Some(layer_of(id, &files, Some(k))?.0 as usize),
        None => None,
    };
    let explorer = d.explorer.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::NOT_IMPLEMENTED,
            "UNIMPLEMENTED",
            "this coordinator has no skill explorer (its binary does not link the environments)",
        )
    })?;
    let permit = d.rollouts.clone().try_acquire_owned().map_err(|_| {
        ApiError::new(
            StatusCode::TOO_MANY_REQUESTS,
            "RESOURCE_EXHAUSTED",
            "another rollout is running; try again when it has ended",
        )
    })?;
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
