//! The daemon's HTTP API: what the store holds (components, runs, branch
//! analysis, per-patch scores, the shape embedding, alerts, files that
//! failed), Prometheus metrics, a VTK file of the scores for ParaView and a
//! live stream of new alerts (server-sent events), and the browser
//! dashboard ([`dashboard`]) that shows them.
//!
//! Every endpoint except `/health` and the dashboard's static files (no
//! data in them: a browser navigation cannot send a header) asks for `Authorization: Bearer <token>`
//! when a token is configured. Errors are JSON `{"error": "..."}` with a
//! status that says what went wrong: 401 (token), 404 (unknown component),
//! 409 (the component exists but has no analysis / too few timesteps yet),
//! 500 (the store failed).
//!
//! Every peer is treated as hostile ([`serve_with`], [`Limits`]): a request
//! head must arrive within the header timeout, a kept-alive connection
//! waiting for its next request is closed after the idle timeout, one
//! whose client takes no byte of an answer (or of the alert stream) for
//! the write timeout is dropped, and at most `max_connections` are served
//! at once (past that a connection gets a 503 at once and is closed,
//! counted in `cosma_api_refused_total`). At most `max_streams` of them
//! are alert streams (axum's `Sse`; past that `/alerts/stream` answers 503,
//! counted in `cosma_api_streams_refused_total`), so streams never hold the
//! connections requests need. The streams end at shutdown.

mod conn;
pub mod dashboard;
pub mod metrics;
pub mod operator;
pub mod types;

use crate::analysis::Embeddings;
use crate::mesh::io::write_vtk;
use crate::mesh::{Scalars, TriMesh};
use crate::store::{Alert, ComponentRecord, Failure, ScoresRecord, Store, StoreError};
use axum::extract::{Path, Query, Request, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use metrics::Counters;
use std::future::Future;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{broadcast, watch, OwnedSemaphorePermit, Semaphore};
use types::{
    ComponentDetail, ComponentSummary, Embedding, ErrorAnswer, Health, PartMesh, PatchEmbedding, PatchScore, RunPoints,
    RunSummary, Scores,
};

/// What the handlers share.
#[derive(Clone)]
pub struct ApiState {
    /// The daemon's store.
    pub store: Arc<Store>,
    /// The service's counters (for `/metrics`).
    pub counters: Arc<Counters>,
    /// Bearer token every endpoint but `/health` asks for; none: open.
    pub token: Option<String>,
    /// New alerts, as the service raises them (for `/alerts/stream`).
    pub alerts: broadcast::Sender<Alert>,
    /// Becomes true at shutdown, ending the alert streams; [`serve`] sets
    /// it (None: a router used without [`serve`]).
    pub stop: Option<watch::Receiver<bool>>,
    /// The pipeline's operator channel (`POST /components/{c}/remesh`);
    /// None: a router without a pipeline, which answers 503 there.
    pub remesh: Option<operator::Remesher>,
}

/// An error answer: a status and `{"error": message}`.
#[derive(Debug)]
struct ApiError {
    status: StatusCode,
    message: String,
}

impl ApiError {
    fn new(status: StatusCode, message: impl Into<String>) -> Self {
        Self { status, message: message.into() }
    }

    fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, message)
    }

    fn unknown(component: &str) -> Self {
        Self::new(StatusCode::NOT_FOUND, format!("unknown component {component:?}"))
    }

    /// 409, not 404: the component exists, its analysis just has not run
    /// (fewer than `min_runs` finished runs) or found no scores yet.
    fn not_yet(message: impl Into<String>) -> Self {
        Self::new(StatusCode::CONFLICT, message)
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        tracing::warn!("API: {e}");
        Self::internal(e.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(ErrorAnswer { error: self.message })).into_response()
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// The API's routes on `state`.
pub fn router(state: ApiState) -> Router {
    let protected = Router::new()
        .route("/metrics", get(metrics))
        .route("/components", get(components))
        .route("/components/{component}", get(component))
        .route("/components/{component}/runs", get(runs))
        .route("/components/{component}/scores", get(scores))
        .route("/components/{component}/scores.vtk", get(scores_vtk))
        .route("/components/{component}/embedding", get(embedding))
        .route("/components/{component}/mesh", get(mesh))
        .route("/components/{component}/patches/{patch}/embedding", get(patch_embedding))
        .route("/components/{component}/remesh", axum::routing::post(operator::remesh))
        .route("/alerts", get(alerts))
        .route("/failures", get(failures))
        .route("/alerts/stream", get(alert_stream))
        .route_layer(middleware::from_fn_with_state(state.clone(), auth));
    Router::new()
        .route("/health", get(health))
        .merge(dashboard::routes())
        .merge(protected)
        .fallback(|| async { ApiError::new(StatusCode::NOT_FOUND, "no such endpoint") })
        .with_state(state)
}

// The defaults and the type of what a connection may cost live with the
// `[http]` table that sets them (the configuration is the lower layer).
pub use crate::config::{Limits, HEADER_TIMEOUT, IDLE_TIMEOUT, MAX_CONNECTIONS, WRITE_TIMEOUT};

/// How long requests in flight (and alert streams) get to end at shutdown.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// [`serve_with`] under the default [`Limits`].
pub async fn serve(
    listener: TcpListener,
    state: ApiState,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    serve_with(listener, state, Limits::default(), shutdown).await
}

/// Serves the API on `listener` until `shutdown` resolves, then stops
/// accepting, ends the alert streams and waits (at most
/// two seconds) for the requests in flight.
///
/// Each connection is served by hyper's HTTP/1 server (keep-alive on)
/// under one of `limits.max_connections` permits and the timeouts of
/// `limits`; one that finds no permit free gets `503 Service Unavailable`
/// and is closed.
pub async fn serve_with(
    listener: TcpListener,
    state: ApiState,
    limits: Limits,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> std::io::Result<()> {
    let (stop_tx, stop_rx) = watch::channel(false);
    let streams = StreamPermits(Arc::new(Semaphore::new(limits.max_streams.max(1))));
    let app = router(ApiState { stop: Some(stop_rx.clone()), ..state.clone() }).layer(axum::Extension(streams));
    let permits = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let mut tasks = tokio::task::JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => match permits.clone().try_acquire_owned() {
                    Ok(permit) => {
                        let (app, stop, counters) = (app.clone(), stop_rx.clone(), state.counters.clone());
                        tasks.spawn(connection(stream, app, stop, permit, counters, limits));
                    }
                    Err(_) => {
                        state.counters.api_refused.fetch_add(1, Ordering::Relaxed);
                        tasks.spawn(refuse(stream));
                    }
                },
                Err(e) => {
                    // Out of file descriptors and the like: back off rather
                    // than spin.
                    tracing::warn!("API accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            },
            Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
        }
    }
    drop(listener);
    let _ = stop_tx.send(true);
    let drained = tokio::time::timeout(SHUTDOWN_GRACE, async { while tasks.join_next().await.is_some() {} });
    if drained.await.is_err() {
        tasks.abort_all();
    }
    Ok(())
}

/// One connection, kept alive between requests, under `limits`: closed
/// once idle for the idle timeout, dropped when a write stalls for the
/// write timeout (the error ends hyper's connection); at shutdown it is
/// asked to end gracefully and cut after [`SHUTDOWN_GRACE`].
async fn connection(
    stream: TcpStream,
    app: Router,
    mut stop: watch::Receiver<bool>,
    _permit: OwnedSemaphorePermit,
    counters: Arc<Counters>,
    limits: Limits,
) {
    counters.api_connections.fetch_add(1, Ordering::Relaxed);
    let activity = conn::Activity::new();
    let io = conn::Guarded::new(stream, limits.write_timeout, activity.clone());
    let app = hyper_util::service::TowerToHyperService::new(app);
    let busy = activity.clone();
    let service = hyper::service::service_fn(move |request| {
        // Busy from the request until hyper drops the answer's body.
        let guard = busy.begin();
        let answer = hyper::service::Service::call(&app, request);
        async move { answer.await.map(|r: Response| r.map(|body| conn::Tracked { body, _busy: guard })) }
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(hyper_util::rt::TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        .serve_connection(hyper_util::rt::TokioIo::new(io), service);
    tokio::pin!(conn);
    let ended = tokio::select! {
        r = conn.as_mut() => {
            if let Err(e) = r {
                if timed_out(&e) {
                    counters.api_timed_out.fetch_add(1, Ordering::Relaxed);
                }
                // Debug only: a flood of stalled clients would fill the log.
                tracing::debug!("API connection ended: {e}");
            }
            true
        }
        _ = stopped(&mut stop) => false,
        _ = activity.idle_for(limits.idle_timeout) => false,
    };
    if !ended {
        // Idle: closes at once; at shutdown: the answer in flight first.
        conn.as_mut().graceful_shutdown();
        let _ = tokio::time::timeout(SHUTDOWN_GRACE, conn).await;
    }
    counters.api_connections.fetch_sub(1, Ordering::Relaxed);
}

/// Whether hyper ended a connection for a timeout: its own header timeout,
/// or the write timeout of [`conn::Guarded`] (an I/O error under it).
fn timed_out(e: &hyper::Error) -> bool {
    let io = std::error::Error::source(e).and_then(|s| s.downcast_ref::<std::io::Error>());
    e.is_timeout() || io.is_some_and(|io| io.kind() == std::io::ErrorKind::TimedOut)
}

/// Answers a connection past the cap: 503, then closed (the write given a
/// second: a client that does not read is not waited for).
async fn refuse(mut stream: TcpStream) {
    let body = serde_json::to_string(&ErrorAnswer { error: "too many connections; try again shortly".into() })
        .expect("an error answer serialises");
    let answer = format!(
        "HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\nRetry-After: 1\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = tokio::time::timeout(Duration::from_secs(1), async {
        let _ = stream.write_all(answer.as_bytes()).await;
        let _ = stream.shutdown().await;
    })
    .await;
}

/// Resolves once `stop` is true (or its sender is gone). The guard
/// `wait_for` returns is dropped here: it is not `Send`.
async fn stopped(stop: &mut watch::Receiver<bool>) {
    let _ = stop.wait_for(|s| *s).await;
}

/// `GET /alerts/stream`: `text/event-stream` with a `: connected` comment,
/// one `event: alert` (JSON data, the alert id as SSE id) per alert sent
/// on the broadcast channel, `event: lagged` when a slow client missed
/// some (they are in `/alerts`), and a keep-alive comment every 15 s, until
/// the client goes, the channel closes or the server shuts down.
/// The alert streams [`serve_with`] may serve at once (`Limits::max_streams`);
/// a router used without it serves any number.
#[derive(Clone)]
struct StreamPermits(Arc<Semaphore>);

async fn alert_stream(State(state): State<ApiState>, permits: Option<axum::Extension<StreamPermits>>) -> Response {
    use axum::response::sse::{Event, KeepAlive, Sse};
    // Held by the stream for as long as it lasts.
    let permit = match permits.map(|p| p.0 .0.clone().try_acquire_owned()) {
        Some(Err(_)) => {
            state.counters.api_streams_refused.fetch_add(1, Ordering::Relaxed);
            return ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "too many alert streams open (http.max_streams); try again later",
            )
            .into_response();
        }
        Some(Ok(p)) => Some(p),
        None => None,
    };
    // Subscribed before the answer goes out: an alert sent after the client
    // sees the headers is never missed.
    let alerts = state.alerts.subscribe();
    let stop = state.stop.clone();
    let first =
        futures_util::stream::once(async { Ok::<_, std::convert::Infallible>(Event::default().comment("connected")) });
    let rest = futures_util::stream::unfold((alerts, stop, permit), |(mut alerts, mut stop, permit)| async move {
        let next = tokio::select! {
            a = alerts.recv() => a,
            _ = async {
                match stop.as_mut() {
                    Some(s) => stopped(s).await,
                    None => std::future::pending().await,
                }
            } => return None,
        };
        let event = match next {
            Ok(alert) => match serde_json::to_string(&alert) {
                // One line of JSON: SSE data may not contain newlines.
                Ok(data) => Event::default().event("alert").id(alert.id.to_string()).data(data),
                Err(e) => Event::default().comment(format!("alert {} not serialisable: {e}", alert.id)),
            },
            Err(broadcast::error::RecvError::Lagged(n)) => {
                Event::default().event("lagged").data(format!("{{\"missed\":{n}}}"))
            }
            Err(broadcast::error::RecvError::Closed) => return None,
        };
        Some((Ok(event), (alerts, stop, permit)))
    });
    let mut response = Sse::new(futures_util::StreamExt::chain(first, rest))
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(15)).text("keep-alive"))
        .into_response();
    response.headers_mut().insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    response
}

/// Whether an `Authorization` value is `Bearer <token>`. Compares without
/// stopping at the first difference, so timing tells nothing about the
/// token.
fn bearer_matches(value: Option<&str>, token: &str) -> bool {
    // The scheme is case-insensitive (RFC 9110, 11.1); the token is not.
    let Some((scheme, given)) = value.and_then(|v| v.trim().split_once(' ')) else { return false };
    if !scheme.eq_ignore_ascii_case("bearer") {
        return false;
    }
    let given = given.trim();
    given.len() == token.len() && given.bytes().zip(token.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0
}

/// 401 unless the request bears the token (when there is one).
async fn auth(State(state): State<ApiState>, headers: HeaderMap, request: Request, next: Next) -> Response {
    if let Some(token) = &state.token {
        let value = headers.get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
        if !bearer_matches(value, token) {
            let mut r = ApiError::new(StatusCode::UNAUTHORIZED, "missing or wrong bearer token").into_response();
            r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            return r;
        }
    }
    next.run(request).await
}

/// Runs store work that can take a while (scans of every step, remeshing
/// structures, PCA) on the blocking pool, so it does not hold up the
/// runtime's worker threads and with them every other request.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> ApiResult<T> + Send + 'static) -> ApiResult<T> {
    tokio::task::spawn_blocking(f).await.map_err(|e| ApiError::internal(format!("API task failed: {e}")))?
}

/// A component's record, or 404 naming it. A plain sled get, fine inline.
fn record(store: &Store, name: &str) -> ApiResult<ComponentRecord> {
    store.component(name)?.ok_or_else(|| ApiError::unknown(name))
}

/// `GET /health`: `{"status":"ok","steps":N,"token":bool}`, no token needed.
async fn health(State(state): State<ApiState>) -> Json<Health> {
    Json(Health { status: "ok".into(), steps: state.store.num_steps(), token: state.token.is_some() })
}

/// `GET /metrics`: the counters in the Prometheus text format.
async fn metrics(State(state): State<ApiState>) -> Response {
    let c = &state.counters;
    let mut out = String::new();
    fn metric_into(out: &mut String, name: &str, kind: &str, help: &str, value: u64) {
        out.push_str(&format!("# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {value}\n"));
    }
    let metric =
        |out: &mut String, name: &str, kind: &str, help: &str, value: u64| metric_into(out, name, kind, help, value);
    let load = |a: &std::sync::atomic::AtomicU64| a.load(Ordering::Relaxed);
    metric(&mut out, "cosma_timesteps_ingested_total", "counter", "Timesteps encoded and stored.", load(&c.ingested));
    metric(
        &mut out,
        "cosma_timesteps_failed_total",
        "counter",
        "Timesteps that failed (bad file, wrong connectivity, ...).",
        load(&c.failed),
    );
    metric(
        &mut out,
        "cosma_timesteps_duplicate_total",
        "counter",
        "Timesteps reported again and not stored twice.",
        load(&c.duplicates),
    );
    metric(&mut out, "cosma_runs_finished_total", "counter", "Runs completed.", load(&c.runs_finished));
    metric(&mut out, "cosma_alerts_total", "counter", "Alerts raised (runs in no existing branch).", load(&c.alerts));
    metric(&mut out, "cosma_api_connections", "gauge", "API connections open now.", load(&c.api_connections));
    metric(
        &mut out,
        "cosma_api_refused_total",
        "counter",
        "API connections refused with 503 because http.max_connections were open.",
        load(&c.api_refused),
    );
    metric(
        &mut out,
        "cosma_api_streams_refused_total",
        "counter",
        "Alert streams refused with 503 because http.max_streams were open.",
        load(&c.api_streams_refused),
    );
    metric(
        &mut out,
        "cosma_api_timed_out_total",
        "counter",
        "API connections cut because the client sent no request head in time or took no byte of an answer.",
        load(&c.api_timed_out),
    );
    metric(&mut out, "cosma_store_timesteps", "gauge", "Timesteps in the store.", state.store.num_steps() as u64);
    c.ingest_latency.render(
        "cosma_ingest_latency_seconds",
        "From the pipeline taking a complete file to its latents stored and flushed.",
        &mut out,
    );
    c.encode_seconds.render("cosma_encode_seconds", "Network time per timestep (batch time / batch size).", &mut out);
    c.analysis_seconds.render(
        "cosma_analysis_seconds",
        "Branches, scores and novelty of a component after a run finished.",
        &mut out,
    );
    c.queues.render(&mut out);
    let hooks = c.webhook_stats();
    for (name, help, value) in [
        ("cosma_webhook_delivered_total", "Alert deliveries a webhook answered with 2xx.", hooks.delivered),
        ("cosma_webhook_failed_total", "Alert deliveries given up (refused, or every attempt failed).", hooks.failed),
        ("cosma_webhook_retried_total", "Webhook attempts after a failed one.", hooks.retried),
        ("cosma_webhook_dropped_total", "Alerts dropped from a full webhook queue.", hooks.dropped),
    ] {
        metric(&mut out, name, "counter", help, value);
    }
    metric(&mut out, "cosma_webhook_pending", "gauge", "Alert deliveries queued or in flight.", hooks.pending);
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], out).into_response()
}

/// The summary of one component that `/components` lists.
fn summary(store: &Store, rec: &ComponentRecord) -> ApiResult<ComponentSummary> {
    let runs = store.runs(&rec.name)?;
    let analysis = store.analysis(&rec.name)?;
    Ok(ComponentSummary {
        name: rec.name.clone(),
        level: rec.level,
        // One patch per base face.
        patches: rec.base_faces.len(),
        runs: runs.len(),
        finished_runs: runs.iter().filter(|r| r.finished).count(),
        branches: analysis.map(|a| a.branches.count),
    })
}

/// `GET /components`.
async fn components(State(state): State<ApiState>) -> ApiResult<Json<Vec<ComponentSummary>>> {
    let store = &state.store;
    let mut out = Vec::new();
    for name in store.component_names()? {
        // A component removed between the listing and the get is skipped.
        if let Some(rec) = store.component(&name)? {
            out.push(summary(store, &rec)?);
        }
    }
    Ok(Json(out))
}

/// `GET /components/{c}`: the summary plus the reference and mesh sizes.
async fn component(State(state): State<ApiState>, Path(name): Path<String>) -> ApiResult<Json<ComponentDetail>> {
    let rec = record(&state.store, &name)?;
    Ok(Json(ComponentDetail {
        summary: summary(&state.store, &rec)?,
        reference: rec.reference.clone(),
        vertices: rec.rest_positions.len(),
        faces: rec.rest_faces.len(),
        base_vertices: rec.base_positions.len(),
        base_faces: rec.base_faces.len(),
        frame: rec.frame,
        created: rec.created,
    }))
}

/// `GET /components/{c}/runs`: run records with their step counts (and
/// first / last step; for d3plot runs the solver's error if it failed, the
/// states' times and deleted area). Counting decodes every step record, so
/// blocking.
async fn runs(State(state): State<ApiState>, Path(name): Path<String>) -> ApiResult<Json<Vec<RunSummary>>> {
    blocking(move || {
        let store = &state.store;
        record(store, &name)?;
        let mut out = Vec::new();
        for r in store.runs(&name)? {
            let steps = store.steps(&name, &r.name)?;
            // d3plot runs: per state its time and the share of the
            // component's area deleted (eroded); None for mesh files.
            let per_step = |f: fn(&crate::store::StepRecord) -> Option<f64>| {
                steps.iter().any(|(_, s)| f(s).is_some()).then(|| steps.iter().map(|(_, s)| f(s)).collect())
            };
            out.push(RunSummary {
                finished: r.finished,
                branch: r.branch,
                distance: r.distance,
                steps: steps.len(),
                first_step: steps.first().map(|(k, _)| *k),
                last_step: steps.last().map(|(k, _)| *k),
                times: per_step(|s| s.time),
                deleted_area: per_step(|s| s.deleted_area),
                live: if r.finished { None } else { store.live(&name, &r.name)? },
                failed: r.failed,
                name: r.name,
            });
        }
        Ok(Json(out))
    })
    .await
}

/// The stored headline score per patch (NaN where the analysis has none)
/// and the raw scores, or 409 when the analysis has none.
fn headline(store: &Store, name: &str) -> ApiResult<(Vec<f64>, Option<ScoresRecord>)> {
    let analysis = store.analysis(name)?.ok_or_else(|| {
        ApiError::not_yet(format!(
            "no scores yet for component {name:?}: it has not been analysed (too few finished runs)"
        ))
    })?;
    let Some(values) = analysis.headline else {
        return Err(ApiError::not_yet(format!(
            "no scores yet for component {name:?}: the analysis found fewer than two branches"
        )));
    };
    Ok((values, analysis.scores))
}

/// A stored component rebuilt (for centroids and the patch of each face).
fn rebuilt(rec: &ComponentRecord) -> ApiResult<crate::component::Component> {
    rec.to_component().map_err(|e| ApiError::internal(e.to_string()))
}

/// `GET /components/{c}/scores`: per patch its centroid and headline
/// score, plus the raw per-branch-pair scores. Rebuilding the patch
/// structure (for the centroids) is real work, so blocking.
async fn scores(State(state): State<ApiState>, Path(name): Path<String>) -> ApiResult<Json<Scores>> {
    blocking(move || {
        let rec = record(&state.store, &name)?;
        let (values, raw) = headline(&state.store, &name)?;
        let centroids = rebuilt(&rec)?.patch_centroids();
        if values.len() != centroids.len() {
            return Err(ApiError::internal(format!(
                "component {name:?}: {} headline scores for {} patches",
                values.len(),
                centroids.len()
            )));
        }
        let patches = values
            .iter()
            .zip(&centroids)
            .enumerate()
            .map(|(patch, (s, &centroid))| PatchScore { patch, centroid, score: s.is_finite().then_some(*s) })
            .collect();
        Ok(Json(Scores { component: name, patches, scores: raw }))
    })
    .await
}

/// `GET /components/{c}/scores.vtk`: the template with the headline score
/// of each face's patch as `CELL_DATA`, legacy VTK text for ParaView.
async fn scores_vtk(State(state): State<ApiState>, Path(name): Path<String>) -> ApiResult<Response> {
    blocking(move || {
        let rec = record(&state.store, &name)?;
        let (values, _) = headline(&state.store, &name)?;
        let component = rebuilt(&rec)?;
        // The semi-regular face order, which `face_patches` follows.
        let mesh = TriMesh { positions: component.rest.positions.clone(), faces: component.semireg.faces() };
        let per_face: Vec<f64> =
            component.face_patches().iter().map(|&p| values.get(p).copied().unwrap_or(f64::NAN)).collect();
        let mut out = Vec::new();
        write_vtk(&mesh, Some(&Scalars::per_face("score", per_face)), &mut out)
            .map_err(|e| ApiError::internal(format!("VTK of component {name:?}: {e}")))?;
        let disposition = format!("attachment; filename=\"{}-scores.vtk\"", name.replace(['"', '\\', '\r', '\n'], "_"));
        let mut r = ([(header::CONTENT_TYPE, "text/plain; charset=utf-8")], out).into_response();
        if let Ok(v) = HeaderValue::from_str(&disposition) {
            r.headers_mut().insert(header::CONTENT_DISPOSITION, v);
        }
        Ok(r)
    })
    .await
}

/// Every run of `name` with steps, as embeddings, with each run's branch.
/// Reads every step, so only on the blocking pool.
fn run_embeddings(store: &Store, name: &str) -> ApiResult<(Embeddings, Vec<Option<usize>>)> {
    let rec = record(store, name)?;
    let patches = rec.base_faces.len().max(1);
    let mut emb: Option<Embeddings> = None;
    let mut branches = Vec::new();
    for r in store.runs(name)? {
        let steps = store.steps(name, &r.name)?;
        if steps.is_empty() {
            continue;
        }
        crate::decisions::add_run(&mut emb, patches, &r.name, &steps)
            .map_err(|e| ApiError::internal(format!("component {name:?}: {e}")))?;
        branches.push(r.branch);
    }
    let emb = emb.ok_or_else(|| ApiError::not_yet(format!("component {name:?} has no timesteps yet")))?;
    Ok((emb, branches))
}

/// A 2D PCA of `emb` as the API answers it, one point per step of each run.
fn embedding_answer(
    name: String,
    emb: &Embeddings,
    branches: Vec<Option<usize>>,
    pca: crate::analysis::embed::Embedding2d,
) -> Embedding {
    let runs = emb
        .runs()
        .iter()
        .zip(pca.points)
        .zip(branches)
        .map(|((r, points), branch)| RunPoints { run: r.name.clone(), branch, steps: r.steps.clone(), points })
        .collect();
    Embedding { component: name, explained: pca.projection.explained_ratio(), runs }
}

/// `GET /components/{c}/embedding`: the 2D shape PCA over every step of
/// every run, computed now (not stored). Reads every step and fits a PCA,
/// so blocking.
async fn embedding(State(state): State<ApiState>, Path(name): Path<String>) -> ApiResult<Json<Embedding>> {
    blocking(move || {
        let (emb, branches) = run_embeddings(&state.store, &name)?;
        let pca =
            emb.shape_pca().map_err(|e| ApiError::not_yet(format!("no embedding yet for component {name:?}: {e}")))?;
        Ok(Json(embedding_answer(name, &emb, branches, pca)))
    })
    .await
}

/// `GET /components/{c}/patches/{p}/embedding`: the 2D PCA of patch `p`'s
/// own latents over every step of every run (what the dashboard shows for
/// a clicked patch); 404 for a patch the component does not have.
async fn patch_embedding(
    State(state): State<ApiState>,
    Path((name, patch)): Path<(String, usize)>,
) -> ApiResult<Json<PatchEmbedding>> {
    blocking(move || {
        let patches = record(&state.store, &name)?.base_faces.len();
        if patch >= patches {
            return Err(ApiError::new(
                StatusCode::NOT_FOUND,
                format!("component {name:?} has {patches} patches, no patch {patch}"),
            ));
        }
        let (emb, branches) = run_embeddings(&state.store, &name)?;
        let pca = emb
            .patch_pca(patch)
            .map_err(|e| ApiError::not_yet(format!("no embedding yet for patch {patch} of component {name:?}: {e}")))?;
        Ok(Json(PatchEmbedding { patch, embedding: embedding_answer(name, &emb, branches, pca) }))
    })
    .await
}

/// The most faces `/components/{c}/mesh` sends: a browser draws that many
/// flat-shaded in a moment; a larger template is for `scores.vtk`.
pub const MAX_MESH_FACES: usize = 1 << 21;

/// The query of `/components/{c}/mesh`: a run and a step, or neither.
#[derive(Debug, serde::Deserialize)]
struct MeshQuery {
    run: Option<String>,
    step: Option<u64>,
}

/// `GET /components/{c}/mesh[?run=R&step=S]`: the semi-regular mesh with
/// each face's patch; the template at rest, or the positions of step `S`
/// of run `R` read again from the file its step record names (a mesh
/// file of the component, or a d3plot family split by the default part
/// selection). 400 for half a query, 404 for a step not stored, 409 when
/// its file cannot be read any more, 413 for a template over
/// [`MAX_MESH_FACES`]. Rebuilds the component and may read a file, so
/// blocking.
async fn mesh(
    State(state): State<ApiState>,
    Path(name): Path<String>,
    Query(q): Query<MeshQuery>,
) -> ApiResult<Json<PartMesh>> {
    blocking(move || {
        let rec = record(&state.store, &name)?;
        if rec.rest_faces.len() > MAX_MESH_FACES {
            return Err(ApiError::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                format!(
                    "component {name:?} has {} faces, more than the {MAX_MESH_FACES} the dashboard draws; open scores.vtk in ParaView",
                    rec.rest_faces.len()
                ),
            ));
        }
        let component = rebuilt(&rec)?;
        let positions = match (&q.run, q.step) {
            (None, None) => component.rest.positions.clone(),
            (Some(run), Some(step)) => step_positions(&state.store, &component, &name, run, step)?,
            _ => return Err(ApiError::new(StatusCode::BAD_REQUEST, "give both run and step, or neither")),
        };
        Ok(Json(PartMesh {
            component: name,
            run: q.run,
            step: q.step,
            level: rec.level,
            patches: rec.base_faces.len(),
            positions: positions.iter().flat_map(|p| p.map(|c| c as f32)).collect(),
            faces: component.semireg.faces().iter().flatten().copied().collect(),
            face_patches: component.face_patches().iter().map(|&p| p as u32).collect(),
        }))
    })
    .await
}

/// The semi-regular positions of step `step` of `run`, read again from the
/// file its record names.
fn step_positions(
    store: &Store,
    component: &crate::component::Component,
    name: &str,
    run: &str,
    step: u64,
) -> ApiResult<Vec<[f64; 3]>> {
    let missing =
        || ApiError::new(StatusCode::NOT_FOUND, format!("run {run:?} of component {name:?} has no step {step}"));
    let steps = store.steps(name, run)?;
    let (_, rec) = steps.iter().find(|(k, _)| *k == step).ok_or_else(missing)?;
    let unreadable = |e: String| {
        ApiError::not_yet(format!("step {step} of run {run:?} cannot be read from {}: {e}", rec.source.display()))
    };
    let file_name = rec.source.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
    let limit = crate::mesh::io::DEFAULT_MAX_FILE_BYTES;
    let mesh = if crate::source::family_member(&file_name).is_some() {
        let dir = rec.source.parent().unwrap_or(std::path::Path::new(""));
        let family = crate::source::d3plot::FamilyRun::open_limited(dir, &Default::default(), limit)
            .map_err(|e| unreadable(e.to_string()))?;
        let index = family
            .components()
            .components
            .iter()
            .position(|c| c.name == name)
            .ok_or_else(|| unreadable("no such part under the default part selection".into()))?;
        family.read(step as usize, index).map_err(|e| unreadable(e.to_string()))?.mesh
    } else {
        crate::mesh::io::read_mesh_limited(&rec.source, limit).map_err(|e| unreadable(e.to_string()))?
    };
    let mut out = Vec::new();
    component.semireg_positions(&mesh, &mut out).map_err(|e| unreadable(e.to_string()))?;
    Ok(out)
}

/// `GET /alerts`: every alert, oldest first.
async fn alerts(State(state): State<ApiState>) -> ApiResult<Json<Vec<Alert>>> {
    Ok(Json(state.store.alerts()?))
}

/// `GET /failures`: every timestep file that could not be ingested, with
/// its last error, by path.
async fn failures(State(state): State<ApiState>) -> ApiResult<Json<Vec<Failure>>> {
    let store = state.store.clone();
    blocking(move || Ok(store.failures()?)).await.map(Json)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bearer_tokens_must_match_exactly() {
        assert!(bearer_matches(Some("Bearer s3cret"), "s3cret"));
        assert!(!bearer_matches(Some("Bearer s3cre"), "s3cret"));
        assert!(!bearer_matches(Some("Bearer s3cret!"), "s3cret"));
        assert!(!bearer_matches(Some("s3cret"), "s3cret"));
        assert!(!bearer_matches(None, "s3cret"));
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive_and_the_token_is_not() {
        assert!(bearer_matches(Some("bearer s3cret"), "s3cret"));
        assert!(bearer_matches(Some("BEARER  s3cret "), "s3cret"));
        assert!(!bearer_matches(Some("bearer S3CRET"), "s3cret"));
        assert!(!bearer_matches(Some("Basic s3cret"), "s3cret"));
    }
}
