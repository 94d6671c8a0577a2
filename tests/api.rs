//! The HTTP API over a real socket: a store with one small component (a
//! subdivided icosahedron, 20 patches), two runs of random latents, an
//! analysis and an alert; raw HTTP/1.1 requests check the token, the JSON
//! endpoints, the metrics, the VTK file, the alert stream and the graceful
//! shutdown; hostile clients (stalled heads, clients that never read, idle
//! kept-alive connections) check the server's limits.

use cosma::api::metrics::Counters;
use cosma::api::{serve, serve_with, ApiState, Limits};
use cosma::component::Frame;
use cosma::store::{Alert, AnalysisRecord, ComponentRecord, RunRecord, StepRecord, Store};
use rand::{rngs::StdRng, Rng, SeedableRng};
use serde_json::{json, Value};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

const TOKEN: &str = "s3cret";
const PATCHES: usize = 20;
const LATENT: usize = 10;
const COMPONENT: &str = "rail";

fn alert(id: u64, run: &str) -> Alert {
    Alert {
        id,
        time: 5,
        component: COMPONENT.into(),
        run: run.into(),
        window: [2, 4],
        distance: 4.2,
        patches: vec![(3, [0.1, 0.2, 0.3], 2.5)],
        message: format!("run {run} falls in no existing branch"),
        early: false,
        since: None,
        status: cosma::store::AlertStatus::Raised,
    }
}

/// The store the tests read: one component, runs `run-a` (4 steps) and
/// `run-b` (5 steps), an analysis with 20 headline scores, one alert.
fn fill(store: &Store) {
    let base = cosma::mesh::shapes::icosahedron();
    let (_, rest) = cosma::semireg::subdivide(&base, 1).unwrap();
    store
        .put_component(&ComponentRecord {
            name: COMPONENT.into(),
            reference: PathBuf::from("/r/run-a/rail/step-000.obj"),
            level: 1,
            base_positions: base.positions.clone(),
            base_faces: base.faces.clone(),
            rest_positions: rest.positions.clone(),
            rest_faces: rest.faces.clone(),
            map: None,
            frame: Frame::IDENTITY,
            created: 1,
        })
        .unwrap();
    let mut rng = StdRng::seed_from_u64(7);
    for (run, steps, branch) in [("run-a", 4u64, 0), ("run-b", 5, 1)] {
        store
            .put_run(
                COMPONENT,
                &RunRecord {
                    name: run.into(),
                    finished: true,
                    branch: Some(branch),
                    distance: Some(0.5),
                    finished_seq: None,
                    failed: None,
                },
            )
            .unwrap();
        for k in 0..steps {
            let latents = (0..PATCHES * LATENT).map(|_| rng.random::<f32>() - 0.5).collect();
            let rec = StepRecord {
                latents,
                size: 100,
                mtime_ns: 0,
                source: PathBuf::from(format!("/r/{run}/rail/step-{k:03}.obj")),
                time: None,
                deleted_area: None,
            };
            assert!(store.put_step(COMPONENT, run, 2 * k, &rec).unwrap());
        }
    }
    let headline: Vec<f64> = (0..PATCHES).map(|p| p as f64 / PATCHES as f64).collect();
    store
        .put_analysis(
            COMPONENT,
            &analysis(json!({
                "runs": ["run-a", "run-b"],
                "branches": {"count": 2, "labels": [0, 1], "distance": [0.5, 0.5], "nearest_other": [9.0, 9.0], "radius": [1.0, 1.0], "candidates": [], "silhouette": 0.8, "dims": 1, "explained": 1.0},
                "scores": {"pairs": [{"positive": [0], "negative": [1], "scores": headline, "accuracy": headline, "p_value": []}], "one_vs_rest": [], "folds": 2, "samples": 9},
                "headline": headline,
            })),
        )
        .unwrap();
    store.push_alert(&alert(0, "run-b")).unwrap();
    store.flush().unwrap();
}

/// One request, `Connection: close`, read to EOF: (status, head, body).
async fn request(addr: SocketAddr, path: &str, token: Option<&str>) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: test\r\n{auth}Connection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut raw = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut raw)).await.expect("answer in time").unwrap();
    let text = String::from_utf8_lossy(&raw).into_owned();
    let (head, body) = text.split_once("\r\n\r\n").expect("a head");
    let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("a status");
    // Bodies of unknown length come chunked; undo that for the JSON.
    let body =
        if head.to_ascii_lowercase().contains("transfer-encoding: chunked") { dechunk(body) } else { body.to_string() };
    (status, head.to_string(), body)
}

fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = body.split_once("\r\n") {
        let n = usize::from_str_radix(size.trim(), 16).unwrap();
        if n == 0 {
            break;
        }
        out.push_str(&rest[..n]);
        body = &rest[n + 2..];
    }
    out
}

async fn get_json(addr: SocketAddr, path: &str) -> (u16, Value) {
    let (status, _, body) = request(addr, path, Some(TOKEN)).await;
    (status, serde_json::from_str(&body).unwrap_or_else(|e| panic!("{path}: {e}: {body}")))
}

/// Reads from `s` until `needle` has appeared; returns everything read.
async fn read_until(s: &mut TcpStream, seen: &mut String, needle: &str) {
    let mut buf = [0u8; 1024];
    tokio::time::timeout(Duration::from_secs(5), async {
        while !seen.contains(needle) {
            let n = s.read(&mut buf).await.unwrap();
            assert!(n > 0, "stream closed before {needle:?}: {seen}");
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no {needle:?} in time: {seen}"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn api_serves_the_store_with_a_token_and_streams_alerts() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::open(dir.path()).unwrap());
    fill(&store);
    let counters = Arc::new(Counters::default());
    counters.ingested.store(9, Ordering::Relaxed);
    counters.alerts.store(1, Ordering::Relaxed);
    let (alerts, _) = tokio::sync::broadcast::channel(16);
    let state =
        ApiState { store, counters, token: Some(TOKEN.into()), alerts: alerts.clone(), stop: None, remesh: None };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, state, async {
        let _ = stopped.await;
    }));

    // Health needs no token.
    let (status, _, body) = request(addr, "/health", None).await;
    assert_eq!(status, 200, "{body}");
    let health: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(health["status"], "ok");
    assert_eq!(health["steps"], 9);

    // Everything else does.
    for token in [None, Some("wrong")] {
        let (status, _, body) = request(addr, "/components", token).await;
        assert_eq!(status, 401, "{body}");
        assert!(serde_json::from_str::<Value>(&body).unwrap()["error"].is_string());
    }
    let (status, list) = get_json(addr, "/components").await;
    assert_eq!(status, 200);
    assert_eq!(list.as_array().unwrap().len(), 1);
    assert_eq!(list[0]["name"], COMPONENT);
    assert_eq!(list[0]["patches"], PATCHES);
    assert_eq!(list[0]["runs"], 2);
    assert_eq!(list[0]["finished_runs"], 2);
    assert_eq!(list[0]["branches"], 2);

    let (status, one) = get_json(addr, "/components/rail").await;
    assert_eq!(status, 200);
    assert_eq!(one["faces"], 80);
    assert_eq!(one["vertices"], 42);
    assert_eq!(one["reference"], "/r/run-a/rail/step-000.obj");

    let (status, err) = get_json(addr, "/components/beam").await;
    assert_eq!(status, 404);
    assert!(err["error"].as_str().unwrap().contains("beam"), "{err}");
    let (status, err) = get_json(addr, "/components/beam/scores").await;
    assert_eq!(status, 404, "{err}");

    let (status, runs) = get_json(addr, "/components/rail/runs").await;
    assert_eq!(status, 200);
    let counts: Vec<_> = runs.as_array().unwrap().iter().map(|r| (r["name"].clone(), r["steps"].clone())).collect();
    assert_eq!(counts, vec![(json!("run-a"), json!(4)), (json!("run-b"), json!(5))]);

    let (status, _, metrics) = request(addr, "/metrics", Some(TOKEN)).await;
    assert_eq!(status, 200);
    for line in [
        "cosma_timesteps_ingested_total 9",
        "cosma_timesteps_failed_total 0",
        "cosma_timesteps_duplicate_total 0",
        "cosma_runs_finished_total 0",
        "cosma_alerts_total 1",
        "cosma_store_timesteps 9",
        "# TYPE cosma_store_timesteps gauge",
        "# TYPE cosma_alerts_total counter",
        "# HELP cosma_timesteps_ingested_total ",
    ] {
        assert!(metrics.lines().any(|l| l.starts_with(line)), "no {line:?} in\n{metrics}");
    }

    let (status, scores) = get_json(addr, "/components/rail/scores").await;
    assert_eq!(status, 200, "{scores}");
    let patches = scores["patches"].as_array().unwrap();
    assert_eq!(patches.len(), PATCHES);
    assert_eq!(patches[4]["patch"], 4);
    assert_eq!(patches[4]["score"], 0.2);
    assert_eq!(patches[4]["centroid"].as_array().unwrap().len(), 3);
    assert_eq!(scores["scores"]["folds"], 2);

    let (status, head, vtk) = request(addr, "/components/rail/scores.vtk", Some(TOKEN)).await;
    assert_eq!(status, 200, "{vtk}");
    assert!(head.to_ascii_lowercase().contains("content-type: text/plain"), "{head}");
    assert!(vtk.starts_with("# vtk DataFile"), "{vtk}");
    assert!(vtk.contains("CELL_DATA 80"), "{vtk}");

    let (status, emb) = get_json(addr, "/components/rail/embedding").await;
    assert_eq!(status, 200, "{emb}");
    let runs = emb["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert_eq!(runs[0]["run"], "run-a");
    assert_eq!(runs[0]["steps"], json!([0, 2, 4, 6]));
    assert_eq!(runs[1]["branch"], 1);
    assert_eq!(runs[1]["points"].as_array().unwrap().len(), 5);
    assert_eq!(runs[1]["points"][0].as_array().unwrap().len(), 2);
    assert_eq!(emb["explained"].as_array().unwrap().len(), 2);

    let (status, list) = get_json(addr, "/alerts").await;
    assert_eq!(status, 200);
    assert_eq!(list.as_array().unwrap().len(), 1);
    assert_eq!(list[0]["run"], "run-b");

    // The stream: refused without the token, then an alert sent after
    // connecting arrives as an `alert` event.
    let (status, _, _) = request(addr, "/alerts/stream", None).await;
    assert_eq!(status, 401);
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET /alerts/stream HTTP/1.1\r\nHost: test\r\nAuthorization: Bearer {TOKEN}\r\nAccept: text/event-stream\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut seen = String::new();
    read_until(&mut s, &mut seen, ": connected").await;
    assert!(seen.starts_with("HTTP/1.1 200"), "{seen}");
    assert!(seen.contains("text/event-stream"), "{seen}");
    alerts.send(alert(41, "run-c")).unwrap();
    read_until(&mut s, &mut seen, "\n\n").await;
    read_until(&mut s, &mut seen, "event: alert").await;
    read_until(&mut s, &mut seen, "}\n\n").await;
    let data = seen.lines().find_map(|l| l.strip_prefix("data: ")).expect("a data line");
    let got: Alert = serde_json::from_str(data).unwrap();
    assert_eq!(got, alert(41, "run-c"));

    // Graceful shutdown ends the stream too, and `serve` returns.
    stop.send(()).unwrap();
    let mut rest = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut rest)).await.expect("stream ends").unwrap();
    tokio::time::timeout(Duration::from_secs(5), server).await.expect("serve returns").unwrap().unwrap();
}

/// The API without a token on `store`: its address, the way to stop it
/// and its task.
async fn open_api(
    store: Arc<Store>,
) -> (SocketAddr, tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<std::io::Result<()>>) {
    let (alerts, _) = tokio::sync::broadcast::channel(4);
    let state =
        ApiState { store, counters: Arc::new(Counters::default()), token: None, alerts, stop: None, remesh: None };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, state, async {
        let _ = stopped.await;
    }));
    (addr, stop, server)
}

#[tokio::test]
async fn without_a_token_everything_is_open_and_missing_scores_are_409() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::open(dir.path()).unwrap());
    fill(&store);
    store
        .put_analysis(
            COMPONENT,
            &analysis(json!({"runs": [], "branches": {"count": 1, "labels": [], "distance": [], "nearest_other": [], "radius": [], "candidates": [], "silhouette": null, "dims": 0, "explained": 0.0}, "scores": null, "headline": null})),
        )
        .unwrap();
    let (addr, stop, server) = open_api(store).await;
    let (status, _, _) = request(addr, "/components", None).await;
    assert_eq!(status, 200);
    for path in ["/components/rail/scores", "/components/rail/scores.vtk"] {
        let (status, _, body) = request(addr, path, None).await;
        assert_eq!(status, 409, "{path}: {body}");
        assert!(body.contains("no scores yet"), "{body}");
    }
    let (status, _, _) = request(addr, "/nowhere", None).await;
    assert_eq!(status, 404);
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(5), server).await.expect("serve returns").unwrap().unwrap();
}

#[tokio::test]
async fn a_running_run_says_where_its_latest_state_lies_and_a_finished_one_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::open(dir.path()).unwrap());
    fill(&store);
    let running = RunRecord {
        name: "run-c".into(),
        finished: false,
        branch: None,
        distance: None,
        finished_seq: None,
        failed: None,
    };
    store.put_run(COMPONENT, &running).unwrap();
    let live = cosma::store::LiveRecord {
        step: 6,
        time: 0.006,
        nearest: 1,
        distance: 9.5,
        threshold: 4.25,
        outside: true,
        states: 7,
    };
    store.put_live(COMPONENT, "run-c", &live).unwrap();
    // A record left from before a run finished is not shown for it.
    store.put_live(COMPONENT, "run-a", &cosma::store::LiveRecord { outside: false, ..live.clone() }).unwrap();
    let (addr, stop, server) = open_api(store).await;
    let (status, runs) = get_json(addr, "/components/rail/runs").await;
    assert_eq!(status, 200, "{runs}");
    let typed: Vec<cosma::api::types::RunSummary> = serde_json::from_value(runs).unwrap();
    let by_name = |n: &str| typed.iter().find(|r| r.name == n).unwrap();
    assert_eq!(by_name("run-c").live.as_ref(), Some(&live));
    assert_eq!(by_name("run-a").live, None);
    assert_eq!(by_name("run-b").live, None);
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(5), server).await.expect("serve returns").unwrap().unwrap();
}

/// A server on a fresh store with no token, under `limits`.
struct Server {
    addr: SocketAddr,
    counters: Arc<Counters>,
    store: Arc<Store>,
    /// The alert channel the stream subscribes to (capacity 1024).
    alerts: tokio::sync::broadcast::Sender<Alert>,
    stop: tokio::sync::oneshot::Sender<()>,
    task: tokio::task::JoinHandle<()>,
}

async fn server(limits: Limits) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::open(dir.path().join("store")).unwrap());
    let (alerts, _) = tokio::sync::broadcast::channel(1024);
    let counters = Arc::new(Counters::default());
    let state = ApiState {
        store: store.clone(),
        counters: counters.clone(),
        token: None,
        alerts: alerts.clone(),
        stop: None,
        remesh: None,
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        serve_with(listener, state, limits, async {
            let _ = stopped.await;
        })
        .await
        .unwrap();
        drop(dir);
    });
    Server { addr, counters, store, alerts, stop, task }
}

impl Server {
    async fn stop(self) {
        let _ = self.stop.send(());
        tokio::time::timeout(Duration::from_secs(5), self.task).await.expect("serve returns").unwrap();
    }

    /// Waits until the server counts `n` open connections.
    async fn wait_connections(&self, n: u64, within: Duration) {
        let t = std::time::Instant::now();
        while self.counters.api_connections.load(Ordering::Relaxed) != n {
            assert!(
                t.elapsed() < within,
                "{} connections open after {within:?}, not {n}",
                self.counters.api_connections.load(Ordering::Relaxed)
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

/// A server on a fresh store with no token; returns its address, its
/// counters and the way to stop it.
async fn open_server() -> (SocketAddr, Arc<Counters>, tokio::sync::oneshot::Sender<()>, tokio::task::JoinHandle<()>) {
    let s = server(Limits::default()).await;
    (s.addr, s.counters, s.stop, s.task)
}

/// A client with a small receive buffer that sends `GET path` (kept
/// alive) and then never reads.
async fn non_reader(addr: SocketAddr, path: &str) -> TcpStream {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    // Before connecting, so the window it offers stays small.
    socket.set_recv_buffer_size(4096).unwrap();
    let mut s = socket.connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: test\r\n\r\n").as_bytes()).await.unwrap();
    s
}

/// An alert of about 10 kB.
fn big_alert(id: u64) -> Alert {
    Alert { message: format!("alert {id} ").repeat(1000), ..alert(id, "run-big") }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_its_answer_is_dropped_after_the_write_timeout_and_frees_its_slot() {
    let write_timeout = Duration::from_millis(1500);
    let limits = Limits { write_timeout, max_connections: 4, ..Limits::default() };
    let server = server(limits).await;
    // `/alerts` of 400 alerts of 10 kB: 4 MB, more than the sockets buffer.
    for id in 0..400 {
        server.store.push_alert(&big_alert(id)).unwrap();
    }
    let mut stalled = Vec::new();
    for _ in 0..limits.max_connections {
        stalled.push(non_reader(server.addr, "/alerts").await);
    }
    server.wait_connections(limits.max_connections as u64, Duration::from_secs(5)).await;
    let t = std::time::Instant::now();
    let (status, _, _) = request(server.addr, "/health", None).await;
    assert_eq!(status, 503, "the non-readers hold every slot");
    // Every slot comes free once the writes have stalled for the timeout,
    // while the clients are still connected.
    loop {
        let (status, _, body) = request(server.addr, "/health", None).await;
        if status == 200 {
            break;
        }
        assert_eq!(status, 503, "{body}");
        assert!(t.elapsed() < write_timeout + Duration::from_secs(10), "no slot freed after {:?}", t.elapsed());
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let freed = t.elapsed();
    assert!(freed >= write_timeout / 2, "freed after {freed:?}, well before the timeout");
    server.wait_connections(0, Duration::from_secs(5)).await;
    assert_eq!(server.counters.api_timed_out.load(Ordering::Relaxed), limits.max_connections as u64);
    println!(
        "slots held by non-reading clients freed {freed:?} after they filled them (write timeout {write_timeout:?})"
    );
    // The server closed them: a client that reads now finds the end of
    // the answer cut short.
    let mut s = stalled.pop().unwrap();
    let mut got = Vec::new();
    let _ =
        tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut got)).await.expect("the connection is closed");
    assert!(got.len() < 4_000_000, "{} bytes: the whole answer", got.len());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_idle_keep_alive_connection_is_closed_after_the_idle_timeout() {
    let idle_timeout = Duration::from_millis(1500);
    let server = server(Limits { idle_timeout, ..Limits::default() }).await;
    let mut s = TcpStream::connect(server.addr).await.unwrap();
    let mut seen = String::new();
    // Two requests on the one connection: it is kept alive, and a request
    // within the idle timeout keeps it so.
    for round in 0..2 {
        s.write_all(b"GET /health HTTP/1.1\r\nHost: test\r\n\r\n").await.unwrap();
        read_until(&mut s, &mut seen, "\"status\":\"ok\"").await;
        assert!(!seen.to_ascii_lowercase().contains("connection: close"), "{seen}");
        seen.clear();
        if round == 0 {
            tokio::time::sleep(idle_timeout / 2).await;
        }
    }
    let t = std::time::Instant::now();
    let mut rest = Vec::new();
    tokio::time::timeout(idle_timeout + Duration::from_secs(5), s.read_to_end(&mut rest))
        .await
        .expect("the server closes an idle connection")
        .unwrap();
    let closed = t.elapsed();
    assert!(rest.is_empty(), "{}", String::from_utf8_lossy(&rest));
    assert!(closed >= idle_timeout - Duration::from_millis(100), "closed after {closed:?}");
    server.wait_connections(0, Duration::from_secs(2)).await;
    // Closing an idle connection is routine, not a client at fault.
    assert_eq!(server.counters.api_timed_out.load(Ordering::Relaxed), 0);
    println!("an idle kept-alive connection closed {closed:?} after its last answer (idle timeout {idle_timeout:?})");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_sse_client_that_stops_reading_is_dropped() {
    let write_timeout = Duration::from_millis(1500);
    let server = server(Limits { write_timeout, ..Limits::default() }).await;
    let mut s = non_reader(server.addr, "/alerts/stream").await;
    let mut seen = String::new();
    read_until(&mut s, &mut seen, ": connected").await;
    assert_eq!(server.alerts.receiver_count(), 1);
    // The client stops reading; alerts keep coming, 4 MB in all, more than
    // the sockets buffer, until the stream is gone.
    let t = std::time::Instant::now();
    let mut sent = 0;
    while server.alerts.receiver_count() > 0 {
        assert!(
            t.elapsed() < write_timeout + Duration::from_secs(10),
            "the stream is still served after {:?}",
            t.elapsed()
        );
        if sent < 400 {
            let _ = server.alerts.send(big_alert(sent));
            sent += 1;
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let dropped = t.elapsed();
    assert!(dropped >= write_timeout, "dropped after {dropped:?}");
    server.wait_connections(0, Duration::from_secs(2)).await;
    assert_eq!(server.counters.api_timed_out.load(Ordering::Relaxed), 1);
    println!(
        "a stream that stopped being read dropped {dropped:?} after the first alert (write timeout {write_timeout:?})"
    );
    server.stop().await;
}

#[tokio::test]
async fn a_half_sent_request_head_is_closed_after_the_header_timeout() {
    let (addr, counters, stop, server) = open_server().await;
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(b"GET /health HTTP/1.1\r\nHost: x\r\n").await.unwrap();
    let t = std::time::Instant::now();
    let mut rest = Vec::new();
    let read = tokio::time::timeout(cosma::api::HEADER_TIMEOUT + Duration::from_secs(5), s.read_to_end(&mut rest));
    read.await.expect("the server closes a stalled connection").ok();
    assert!(t.elapsed() >= cosma::api::HEADER_TIMEOUT - Duration::from_millis(500), "{:?}", t.elapsed());
    assert_eq!(counters.api_timed_out.load(Ordering::Relaxed), 1);
    let _ = stop.send(());
    server.await.unwrap();
}

#[tokio::test]
async fn connections_past_the_cap_get_503_and_the_api_still_answers_after() {
    let (addr, counters, stop, server) = open_server().await;
    // Every permit held by a client that sends half a head and waits.
    let mut stalled = Vec::new();
    for _ in 0..cosma::api::MAX_CONNECTIONS {
        let mut s = TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /health HTTP/1.1\r\n").await.unwrap();
        stalled.push(s);
    }
    // Let the server take them all before the one past the cap.
    let t = std::time::Instant::now();
    while counters.api_connections.load(Ordering::Relaxed) < cosma::api::MAX_CONNECTIONS as u64 {
        assert!(t.elapsed() < Duration::from_secs(5), "connections not taken");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let (status, _, body) = request(addr, "/health", None).await;
    assert_eq!(status, 503, "{body}");
    assert_eq!(counters.api_refused.load(Ordering::Relaxed), 1);
    drop(stalled);
    let t = std::time::Instant::now();
    loop {
        let (status, _, _) = request(addr, "/health", None).await;
        if status == 200 {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "the API did not recover");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let (_, _, metrics) = request(addr, "/metrics", None).await;
    assert!(metrics.contains("cosma_api_refused_total"), "{metrics}");
    let _ = stop.send(());
    server.await.unwrap();
}

#[tokio::test]
async fn alert_streams_past_the_stream_cap_get_503_and_requests_are_still_served() {
    let server = server(Limits { max_connections: 8, max_streams: 2, ..Limits::default() }).await;
    let mut open = Vec::new();
    for _ in 0..2 {
        let mut s = TcpStream::connect(server.addr).await.unwrap();
        s.write_all(b"GET /alerts/stream HTTP/1.1\r\nHost: test\r\n\r\n").await.unwrap();
        let mut seen = String::new();
        read_until(&mut s, &mut seen, ": connected").await;
        open.push(s);
    }
    let (status, _, body) = request(server.addr, "/alerts/stream", None).await;
    assert_eq!(status, 503, "{body}");
    assert!(body.contains("http.max_streams"), "{body}");
    assert_eq!(server.counters.api_streams_refused.load(Ordering::Relaxed), 1);
    // The other connections still serve requests.
    let (status, _, _) = request(server.addr, "/health", None).await;
    assert_eq!(status, 200);
    let (_, _, metrics) = request(server.addr, "/metrics", None).await;
    assert!(metrics.contains("cosma_api_streams_refused_total 1"), "{metrics}");
    // A stream that ends gives its place back.
    drop(open.pop());
    let t = std::time::Instant::now();
    loop {
        let mut s = TcpStream::connect(server.addr).await.unwrap();
        s.write_all(b"GET /alerts/stream HTTP/1.1\r\nHost: test\r\n\r\n").await.unwrap();
        let mut head = vec![0u8; 12];
        s.read_exact(&mut head).await.unwrap();
        if head.ends_with(b"200") {
            break;
        }
        assert!(t.elapsed() < Duration::from_secs(5), "no stream place came free: {}", String::from_utf8_lossy(&head));
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    server.stop().await;
}

/// An analysis record from the JSON the store keeps.
fn analysis(v: Value) -> AnalysisRecord {
    serde_json::from_value(v).unwrap()
}

/// A GET with more header lines (`Name: value\r\n` each), read to EOF:
/// (status, head, body).
async fn request_with(addr: SocketAddr, path: &str, headers: &str) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: test\r\n{headers}Connection: close\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let mut raw = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut raw)).await.expect("answer in time").unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a head");
    let head = String::from_utf8_lossy(&raw[..split]).to_ascii_lowercase();
    let status = head.split(' ').nth(1).and_then(|s| s.parse().ok()).expect("a status");
    (status, head, raw[split + 4..].to_vec())
}

/// The value of header `name` (lower case) in a lower-cased head.
fn header<'a>(head: &'a str, name: &str) -> Option<&'a str> {
    head.lines().find_map(|l| l.strip_prefix(name)?.strip_prefix(':')).map(str::trim)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_files_need_no_token_and_its_data_does() {
    let dir = tempfile::tempdir().unwrap();
    let store = Arc::new(Store::open(dir.path().join("store")).unwrap());
    fill(&store);
    let (alerts, _) = tokio::sync::broadcast::channel(4);
    // Step 100 of run-a has its file: the template stretched along x.
    let base = cosma::mesh::shapes::icosahedron();
    let (_, mut stretched) = cosma::semireg::subdivide(&base, 1).unwrap();
    for p in &mut stretched.positions {
        p[0] *= 2.0;
    }
    let file = dir.path().join("step-100.obj");
    cosma::mesh::io::write_mesh(&file, &stretched, None).unwrap();
    let latents = vec![0.0; PATCHES * LATENT];
    let rec = StepRecord { latents, size: 1, mtime_ns: 0, source: file, time: None, deleted_area: None };
    assert!(store.put_step(COMPONENT, "run-a", 100, &rec).unwrap());
    let counters = Arc::new(Counters::default());
    let state = ApiState { store, counters, token: Some(TOKEN.into()), alerts, stop: None, remesh: None };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, state, async {
        let _ = stopped.await;
    }));

    // The page and its files: no token, their types, revalidated or kept.
    let (status, head, page) = request_with(addr, "/", "").await;
    assert_eq!(status, 200, "{head}");
    assert_eq!(header(&head, "content-type"), Some("text/html; charset=utf-8"));
    assert_eq!(header(&head, "cache-control"), Some("no-cache"));
    assert_eq!(header(&head, "x-content-type-options"), Some("nosniff"));
    assert!(String::from_utf8_lossy(&page).contains("/dashboard/app.js"));
    let etag = header(&head, "etag").expect("an etag").to_string();
    let (status, head, body) = request_with(addr, "/", &format!("If-None-Match: {etag}\r\n")).await;
    assert_eq!((status, body.len()), (304, 0), "{head}");
    let (status, _, _) = request_with(addr, "/", "If-None-Match: \"other\"\r\n").await;
    assert_eq!(status, 200);
    for (path, kind) in [("/dashboard/app.js", "text/javascript"), ("/dashboard/style.css", "text/css")] {
        let (status, head, _) = request_with(addr, path, "").await;
        assert_eq!(status, 200, "{path}");
        assert!(header(&head, "content-type").unwrap().starts_with(kind), "{path}: {head}");
        assert_eq!(header(&head, "cache-control"), Some("no-cache"), "{path}");
    }
    let (status, head, three) = request_with(addr, "/dashboard/vendor/three-0.187.0/three.module.js", "").await;
    assert_eq!(status, 200);
    assert_eq!(header(&head, "cache-control"), Some("public, max-age=31536000, immutable"));
    assert_eq!(three.len(), cosma::api::dashboard::asset("vendor/three-0.187.0/three.module.js").unwrap().body.len());
    let (status, _, licence) = request_with(addr, "/dashboard/vendor/three-0.187.0/LICENSE", "").await;
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&licence).starts_with("The MIT License"));
    let (status, _, _) = request_with(addr, "/dashboard/../Cargo.toml", "").await;
    assert_eq!(status, 404);
    let (status, _, body) = request_with(addr, "/health", "").await;
    assert_eq!(status, 200);
    assert_eq!(serde_json::from_slice::<Value>(&body).unwrap()["token"], true);

    // The data the page asks for needs the token.
    for path in ["/components/rail/mesh", "/components/rail/patches/3/embedding"] {
        let (status, _, _) = request(addr, path, None).await;
        assert_eq!(status, 401, "{path}");
    }

    // The template: every semi-regular face with its patch.
    let (status, mesh) = get_json(addr, "/components/rail/mesh").await;
    assert_eq!(status, 200, "{mesh}");
    let mesh: cosma::api::types::PartMesh = serde_json::from_value(mesh).unwrap();
    assert_eq!((mesh.run, mesh.step, mesh.level, mesh.patches), (None, None, 1, PATCHES));
    assert_eq!((mesh.positions.len(), mesh.faces.len(), mesh.face_patches.len()), (42 * 3, 80 * 3, 80));
    // Four faces per patch at level 1, in patch order.
    assert_eq!(&mesh.face_patches[..8], &[0, 0, 0, 0, 1, 1, 1, 1]);
    assert!(mesh.faces.iter().all(|&v| v < 42));

    // A step whose file is there: its positions, read again.
    let (status, step) = get_json(addr, "/components/rail/mesh?run=run-a&step=100").await;
    assert_eq!(status, 200, "{step}");
    let step: cosma::api::types::PartMesh = serde_json::from_value(step).unwrap();
    assert_eq!((step.run.as_deref(), step.step), (Some("run-a"), Some(100)));
    assert_eq!((&step.faces, &step.face_patches), (&mesh.faces, &mesh.face_patches));
    for (v, p) in stretched.positions.iter().enumerate() {
        assert_eq!(&step.positions[3 * v..3 * v + 3], &p.map(|c| c as f32), "vertex {v}");
    }
    let (status, err) = get_json(addr, "/components/rail/mesh?run=run-a&step=2").await;
    assert_eq!(status, 409, "the step's file /r/run-a/... is not there: {err}");
    assert!(err["error"].as_str().unwrap().contains("cannot be read"), "{err}");
    let (status, _) = get_json(addr, "/components/rail/mesh?run=run-a&step=1").await;
    assert_eq!(status, 404, "run-a has steps 0, 2, 4, 6");
    let (status, _) = get_json(addr, "/components/rail/mesh?run=run-a").await;
    assert_eq!(status, 400);

    // A patch's own embedding; a patch the component lacks is 404.
    let (status, emb) = get_json(addr, "/components/rail/patches/3/embedding").await;
    assert_eq!(status, 200, "{emb}");
    assert_eq!(emb["patch"], 3);
    assert_eq!(emb["runs"].as_array().unwrap().len(), 2);
    assert_eq!(emb["runs"][1]["points"].as_array().unwrap().len(), 5);
    let (status, _) = get_json(addr, &format!("/components/rail/patches/{PATCHES}/embedding")).await;
    assert_eq!(status, 404);
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(5), server).await.expect("serve returns").unwrap().unwrap();
}
