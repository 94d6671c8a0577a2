//! The operator's actions on a running daemon, behind the bearer token:
//! `POST /components/{c}/remesh` with `{"run": "...", "step": N}` replaces
//! the component's template by its mesh at that step and keeps its runs
//! (`daemon::retemplate`).
//!
//! The work is done where the component lives, in the pipeline's encoder
//! thread: the handler sends a [`RemeshRequest`] through a bounded channel
//! ([`Remesher`]) and waits for the answer at most [`REPLY_WAIT`], then
//! answers `202` while the work goes on (the pipeline reports when it is
//! done). Answers: `200` with [`Retemplated`], `400` for a run or step
//! that is not there or cannot be used, `404` for an unknown component,
//! `409` while one is already running for that component, `503` when the
//! queue is full or the daemon is stopping.

use super::types::{RemeshRequestBody, Retemplated, StillRunning};
use super::{ApiError, ApiState};
use axum::extract::rejection::JsonRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::Json;
use crossbeam::channel::{bounded, Receiver, Sender, TrySendError};
use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How long the handler waits for the pipeline's answer before it answers
/// `202`: remeshing a component and encoding its runs again takes seconds
/// to minutes, longer than a client should hold a connection.
pub const REPLY_WAIT: Duration = Duration::from_secs(30);

/// Requests waiting for the pipeline at once; past that, `503`.
pub const QUEUE: usize = 4;

/// Why the pipeline did not replace a template, as the API answers it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum OperatorError {
    /// No component of that name (`404`).
    UnknownComponent(String),
    /// The run or step is not there or cannot be used (`400`).
    BadRequest(String),
    /// The component is busy (being remeshed for the first time) (`409`).
    Busy(String),
    /// The store or the model failed (`500`).
    Failed(String),
}

/// One replacement of a template for the pipeline to do. The component is
/// marked running until the request is dropped (done, or lost at
/// shutdown), not merely until the handler stops waiting.
pub struct RemeshRequest {
    /// The component whose template is replaced.
    pub component: String,
    /// The run whose step becomes the template.
    pub run: String,
    /// That step.
    pub step: u64,
    /// Where the answer goes (nobody may be waiting any more).
    pub reply: tokio::sync::oneshot::Sender<Result<Retemplated, OperatorError>>,
    _running: Running,
}

/// Marks a component's replacement running until dropped.
struct Running {
    component: String,
    busy: Arc<Mutex<HashSet<String>>>,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.busy.lock().unwrap_or_else(|e| e.into_inner()).remove(&self.component);
    }
}

/// The API's end of the channel to the pipeline, and which components
/// have a replacement running.
#[derive(Clone)]
pub struct Remesher {
    tx: Sender<RemeshRequest>,
    busy: Arc<Mutex<HashSet<String>>>,
}

impl Remesher {
    /// A remesher and the pipeline's end of its channel ([`QUEUE`] deep).
    pub fn new() -> (Remesher, Receiver<RemeshRequest>) {
        let (tx, rx) = bounded(QUEUE);
        (Remesher { tx, busy: Arc::default() }, rx)
    }

    /// Queues a request, or says why not. The answer comes on the receiver.
    fn send(
        &self,
        component: &str,
        body: RemeshRequestBody,
    ) -> Result<tokio::sync::oneshot::Receiver<Result<Retemplated, OperatorError>>, ApiError> {
        if !self.busy.lock().unwrap_or_else(|e| e.into_inner()).insert(component.to_string()) {
            return Err(ApiError::new(
                StatusCode::CONFLICT,
                format!("a new template for component {component:?} is being made already; wait for it to finish"),
            ));
        }
        let running = Running { component: component.to_string(), busy: self.busy.clone() };
        let (reply, answer) = tokio::sync::oneshot::channel();
        let request = RemeshRequest {
            component: component.to_string(),
            run: body.run,
            step: body.step,
            reply,
            _running: running,
        };
        match self.tx.try_send(request) {
            Ok(()) => Ok(answer),
            Err(TrySendError::Full(_)) => Err(ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                format!("{QUEUE} template replacements are queued already; try again later"),
            )),
            Err(TrySendError::Disconnected(_)) => Err(stopping()),
        }
    }
}

fn stopping() -> ApiError {
    ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "the daemon's pipeline is stopping; try again after a restart")
}

/// `POST /components/{c}/remesh` (see the module doc).
pub(super) async fn remesh(
    State(state): State<ApiState>,
    Path(name): Path<String>,
    body: Result<Json<RemeshRequestBody>, JsonRejection>,
) -> Result<Response, ApiError> {
    if state.store.component(&name)?.is_none() {
        return Err(ApiError::unknown(&name));
    }
    let Json(body) = body.map_err(|e| {
        ApiError::new(StatusCode::BAD_REQUEST, format!("the body must be {{\"run\": \"...\", \"step\": N}}: {e}"))
    })?;
    let Some(remesher) = &state.remesh else {
        return Err(ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "this API is not served by a running pipeline"));
    };
    let answer = remesher.send(&name, body)?;
    match tokio::time::timeout(REPLY_WAIT, answer).await {
        Ok(Ok(Ok(done))) => Ok(Json(done).into_response()),
        Ok(Ok(Err(e))) => Err(match e {
            OperatorError::UnknownComponent(m) => ApiError::new(StatusCode::NOT_FOUND, m),
            OperatorError::BadRequest(m) => ApiError::new(StatusCode::BAD_REQUEST, m),
            OperatorError::Busy(m) => ApiError::new(StatusCode::CONFLICT, m),
            OperatorError::Failed(m) => ApiError::internal(m),
        }),
        Ok(Err(_)) => Err(stopping()),
        Err(_) => {
            let message = format!(
                "still running after {} s; the daemon logs when it is done, and GET /components/{name} shows the new template",
                REPLY_WAIT.as_secs()
            );
            Ok((StatusCode::ACCEPTED, Json(StillRunning { component: name, message })).into_response())
        }
    }
}
