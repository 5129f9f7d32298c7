//! The HTTP API (axum), bound to loopback by default:
//!
//! | route | what |
//! |---|---|
//! | `GET /metrics` | Prometheus exposition |
//! | `GET /healthz` | `ok` while acquisition runs |
//! | `GET /status` | JSON: devices, loop, piezos, beam, recording |
//! | `POST /recording/start` | open a new file and record |
//! | `POST /recording/stop` | finish the current file |
//!
//! Nothing here moves hardware; a route that would must come with an explicit
//! opt-in and a token check (there is none, so there is no token either).

use std::sync::Arc;

use axum::Router;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};

use crate::service::Shared;

#[derive(Clone)]
struct AppState {
    shared: Arc<Shared>,
}

/// The routes over the service's shared state.
pub fn router(shared: Arc<Shared>) -> Router {
    Router::new()
        .route("/metrics", get(metrics))
        .route("/healthz", get(healthz))
        .route("/status", get(status))
        .route("/recording/start", post(recording_start))
        .route("/recording/stop", post(recording_stop))
        .with_state(AppState { shared })
}

async fn metrics(State(app): State<AppState>) -> Response {
    (
        [(header::CONTENT_TYPE, crate::metrics::CONTENT_TYPE)],
        app.shared.metrics.encode(),
    )
        .into_response()
}

async fn healthz(State(app): State<AppState>) -> Response {
    let snap = app
        .shared
        .snapshot
        .lock()
        .map(|s| s.clone())
        .unwrap_or_default();
    if snap.devices.iter().any(|d| d.up) {
        (StatusCode::OK, "ok\n").into_response()
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, "no device delivers data\n").into_response()
    }
}

async fn status(State(app): State<AppState>) -> Response {
    let snap = app
        .shared
        .snapshot
        .lock()
        .map(|s| s.clone())
        .unwrap_or_default();
    let ids: Vec<_> = app
        .shared
        .identities
        .lock()
        .map(|v| v.clone())
        .unwrap_or_default()
        .into_iter()
        .map(|(s, model, serial, firmware)| {
            serde_json::json!({"device": s, "model": model, "serial": serial, "firmware": firmware})
        })
        .collect();
    let body = serde_json::json!({
        "service": {"version": env!("CARGO_PKG_VERSION"), "config": app.shared.describe.0, "bench": app.shared.describe.1},
        "identities": ids,
        "snapshot": snap,
    });
    axum::Json(body).into_response()
}

async fn recording_start(State(app): State<AppState>) -> Response {
    app.shared.recorder.start_recording();
    axum::Json(serde_json::json!({"recording": true})).into_response()
}

async fn recording_stop(State(app): State<AppState>) -> Response {
    app.shared.recorder.stop_recording();
    axum::Json(serde_json::json!({"recording": false})).into_response()
}
