//! The dashboard: a web page and a JSON API over HTTP on the coordinator's own port
//! (`strata up --http ADDR`), and Prometheus metrics at `/metrics`.
//!
//! Everything the page does goes through the same `Runs` service the gRPC clients call (so
//! a request is checked once, the same way), plus the run directory's own files: the
//! per-epoch metrics, the figures, the checkpoints. The page, its script and its style are
//! compiled into the binary; nothing is loaded from elsewhere.
//!
//! ```text
//! GET    /                                    the page
//! GET    /api/runs                            every run            POST /api/runs  start one
//! GET    /api/runs/ID                         a run, its config, layers, figures, checkpoints
//! POST   /api/runs/ID/stop                    DELETE /api/runs/ID (a run that has ended)
//! GET    /api/runs/ID/events?after=N          GET /api/runs/ID/logs?role=&tail=
//! GET    /api/runs/ID/metrics?layer=K&after=E a layer's metrics.csv, as columns
//! GET    /api/runs/ID/stream                  server-sent events: run, metrics, event
//! GET    /api/runs/ID/layers/K/figures/NAME   a figure's bytes (skills/NAME: a skill's frames)
//! GET    /api/runs/ID/rollout?layer=K&z=a,b   one frozen skill's path (&start=s1,s2,..: from
//!                                             that state; &frames=N: N rendered frames)
//! GET    /api/configs/default                 the built-in default config (nav2d)
//! POST   /api/login                           {"token"}: a cookie for the browser
//! GET    /metrics                             Prometheus text format
//! ```
//!
//! With a token (`--token-file`, as for gRPC) every route but the page, its assets and the
//! login wants `Authorization: Bearer TOKEN` or the login's cookie.

mod api;
mod explore;
mod stream;

use crate::explore::Explorer;
use crate::server::Coordinator;
use crate::telemetry::Telemetry;
use axum::Router;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use serde_json::json;
use std::sync::Arc;
use strata_proto::auth::Token;

/// The cookie the login sets.
const COOKIE: &str = "strata_token";

/// What every handler gets.
#[derive(Clone)]
pub struct Dashboard {
    coordinator: Coordinator,
    token: Option<Token>,
    telemetry: Arc<Telemetry>,
    explorer: Option<Arc<dyn Explorer>>,
    /// One rollout at a time: each takes a core (and a renderer) for a while.
    rollouts: Arc<tokio::sync::Semaphore>,
}

impl Dashboard {
    pub fn new(coordinator: Coordinator, token: Option<Token>) -> Self {
        let telemetry = coordinator.telemetry();
        Self {
            coordinator,
            token,
            telemetry,
            explorer: None,
            rollouts: Arc::new(tokio::sync::Semaphore::new(1)),
        }
    }

    /// The skill explorer's rollouts come from `explorer`.
    pub fn with_explorer(mut self, explorer: Option<Arc<dyn Explorer>>) -> Self {
        self.explorer = explorer;
        self
    }

    /// Whether a request carries the token (always, without one).
    fn admits(&self, headers: &HeaderMap) -> bool {
        let Some(token) = &self.token else {
            return true;
        };
        let bearer = headers
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        let cookie = headers
            .get_all(header::COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(';'))
            .find_map(|c| c.trim().strip_prefix(COOKIE)?.strip_prefix('='))
            .and_then(api::from_cookie);
        bearer.is_some_and(|t| token.matches(t)) || cookie.is_some_and(|t| token.matches(&t))
    }

    /// The routes, with the token check and the request counter around them.
    pub fn router(self) -> Router {
        Router::new()
            .route("/", get(api::page))
            .route("/static/{name}", get(api::asset))
            .route("/api/login", post(api::login))
            .route("/api/configs/default", get(api::default_config))
            .route("/api/runs", get(api::list_runs).post(api::start_run))
            .route("/api/runs/{id}", get(api::get_run).delete(api::delete_run))
            .route("/api/runs/{id}/stop", post(api::stop_run))
            .route("/api/runs/{id}/events", get(api::events))
            .route("/api/runs/{id}/logs", get(api::logs))
            .route("/api/runs/{id}/metrics", get(api::metrics))
            .route("/api/runs/{id}/stream", get(stream::stream))
            .route(
                "/api/runs/{id}/layers/{layer}/figures/{name}",
                get(api::figure),
            )
            .route(
                "/api/runs/{id}/layers/{layer}/figures/skills/{name}",
                get(api::skill_frames),
            )
            .route("/api/runs/{id}/rollout", get(explore::rollout))
            .route("/metrics", get(api::prometheus))
            .route_layer(middleware::from_fn_with_state(self.clone(), count))
            .fallback(unmatched)
            .layer(middleware::from_fn_with_state(self.clone(), authorize))
            .with_state(self)
    }
}

/// The page and its assets load without the token (the page asks for it); nothing else does.
async fn authorize(State(d): State<Dashboard>, request: Request, next: Next) -> Response {
    let path = request.uri().path();
    let open = path == "/" || path.starts_with("/static/") || path == "/api/login";
    if open || d.admits(request.headers()) {
        next.run(request).await
    } else {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "UNAUTHENTICATED",
            "this coordinator needs its token: log in on the page, or send Authorization: \
             Bearer TOKEN",
        )
        .into_response()
    }
}

async fn count(State(d): State<Dashboard>, request: Request, next: Next) -> Response {
    // `/api/runs/:id`: braces in a label value trip up some text-format readers.
    let route = request
        .extensions()
        .get::<MatchedPath>()
        .map_or("unmatched".to_string(), |p| {
            p.as_str().replace('{', ":").replace('}', "")
        });
    let response = next.run(request).await;
    d.telemetry.http(&route, response.status().as_u16());
    response
}

async fn unmatched(State(d): State<Dashboard>, request: Request) -> ApiError {
    d.telemetry.http("unmatched", 404);
    ApiError::new(
        StatusCode::NOT_FOUND,
        "NOT_FOUND",
        format!("no such page or API route: {}", request.uri().path()),
    )
}

/// A failed request: `{"error": {"code": "NOT_FOUND", "message": "..."}}` with the HTTP
/// status that goes with the code.
#[derive(Debug)]
pub struct ApiError {
    status: StatusCode,
    code: &'static str,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
        }
    }

    /// A request that names something wrongly: `what` says which part.
    fn invalid(what: &str, message: impl std::fmt::Display) -> Self {
        Self::new(
            StatusCode::BAD_REQUEST,
            "INVALID_ARGUMENT",
            format!("{what}: {message}"),
        )
    }

    /// Something went wrong here, not in the request.
    fn internal(e: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "INTERNAL", e.to_string())
    }

    fn not_found(message: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "NOT_FOUND", message)
    }
}

impl From<tonic::Status> for ApiError {
    fn from(s: tonic::Status) -> Self {
        use tonic::Code;
        let (status, code) = match s.code() {
            Code::InvalidArgument | Code::OutOfRange => {
                (StatusCode::BAD_REQUEST, "INVALID_ARGUMENT")
            }
            Code::NotFound => (StatusCode::NOT_FOUND, "NOT_FOUND"),
            Code::AlreadyExists => (StatusCode::CONFLICT, "ALREADY_EXISTS"),
            Code::FailedPrecondition => (StatusCode::CONFLICT, "FAILED_PRECONDITION"),
            Code::ResourceExhausted => (StatusCode::TOO_MANY_REQUESTS, "RESOURCE_EXHAUSTED"),
            Code::Unauthenticated => (StatusCode::UNAUTHORIZED, "UNAUTHENTICATED"),
            Code::PermissionDenied => (StatusCode::FORBIDDEN, "PERMISSION_DENIED"),
            Code::Unavailable => (StatusCode::SERVICE_UNAVAILABLE, "UNAVAILABLE"),
            Code::DataLoss => (StatusCode::INTERNAL_SERVER_ERROR, "DATA_LOSS"),
            _ => (StatusCode::INTERNAL_SERVER_ERROR, "INTERNAL"),
        };
        Self::new(status, code, s.message())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = json!({"error": {"code": self.code, "message": self.message}});
        (self.status, axum::Json(body)).into_response()
    }
}

/// Serve the dashboard on `listener` until the task is dropped or aborted.
pub async fn serve(listener: tokio::net::TcpListener, dashboard: Dashboard) -> std::io::Result<()> {
    axum::serve(listener, dashboard.router()).await
}
