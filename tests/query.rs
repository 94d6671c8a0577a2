//! `cosma query` against the daemon's HTTP API served in-process (as in
//! tests/api.rs: a store with one small component, two runs, an analysis
//! and an alert): the binary prints what the API answers, as JSON or
//! tables, writes the VTK file, follows the alert stream, and says clearly
//! when there is no daemon, no token or no such component.

use cosma::api::metrics::Counters;
use cosma::api::{serve, ApiState};
use cosma::component::Frame;
use cosma::store::{Alert, AnalysisRecord, ComponentRecord, RunRecord, StepRecord, Store};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

const TOKEN: &str = "s3cret";
const PATCHES: usize = 20;
const LATENT: usize = 10;

fn alert(id: u64, run: &str) -> Alert {
    Alert {
        id,
        time: 1_700_000_000,
        component: "rail".into(),
        run: run.into(),
        window: [2, 4],
        distance: 4.25,
        patches: vec![(3, [0.1, 0.2, 0.3], 2.5)],
        message: format!("run {run} falls in no existing branch"),
        early: false,
        since: None,
        status: cosma::store::AlertStatus::Raised,
    }
}

/// One component `rail` (a subdivided icosahedron, 20 patches), runs
/// `run-a` (4 steps) and `run-b` (5), an analysis, one alert.
fn fill(store: &Store) {
    let base = cosma::mesh::shapes::icosahedron();
    let (_, rest) = cosma::semireg::subdivide(&base, 1).unwrap();
    store
        .put_component(&ComponentRecord {
            name: "rail".into(),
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
    for (r, (run, steps)) in [("run-a", 4u64), ("run-b", 5)].into_iter().enumerate() {
        let rec = RunRecord { finished: true, branch: Some(r), distance: Some(0.5), ..RunRecord::new(run) };
        store.put_run("rail", &rec).unwrap();
        for k in 0..steps {
            // Latents that differ by run and step, enough for a PCA.
            let latents =
                (0..PATCHES * LATENT).map(|i| ((i * 7 + k as usize * 3 + r * 11) % 13) as f32 - 6.0).collect();
            let rec = StepRecord {
                latents,
                size: 100,
                mtime_ns: 0,
                source: PathBuf::from(format!("/r/{run}/{k}.obj")),
                time: None,
                deleted_area: None,
            };
            assert!(store.put_step("rail", run, 2 * k, &rec).unwrap());
        }
    }
    let headline: Vec<f64> = (0..PATCHES).map(|p| p as f64 / PATCHES as f64).collect();
    let analysis = analysis(json!({
        "runs": ["run-a", "run-b"],
        "branches": {"count": 2, "labels": [0, 1], "distance": [0.5, 0.5], "nearest_other": [9.0, 9.0], "radius": [1.0, 1.0], "candidates": [], "silhouette": 0.8, "dims": 1, "explained": 1.0},
        "scores": {"pairs": [{"positive": [0], "negative": [1], "scores": headline, "accuracy": headline, "p_value": []}], "one_vs_rest": [], "folds": 2, "samples": 9},
        "headline": headline,
    }));
    store.put_analysis("rail", &analysis).unwrap();
    store.push_alert(&alert(0, "run-b")).unwrap();
    store.flush().unwrap();
}

/// The API on 127.0.0.1:0, on a runtime of its own; stopped when dropped.
struct Daemon {
    addr: SocketAddr,
    alerts: tokio::sync::broadcast::Sender<Alert>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
    _dir: tempfile::TempDir,
}

impl Daemon {
    fn start(token: Option<&str>) -> Daemon {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(Store::open(dir.path()).unwrap());
        fill(&store);
        let counters = Arc::new(Counters::default());
        counters.ingested.store(9, Ordering::Relaxed);
        let (alerts, _) = tokio::sync::broadcast::channel(16);
        let state = ApiState {
            store,
            counters,
            token: token.map(str::to_string),
            alerts: alerts.clone(),
            stop: None,
            remesh: None,
        };
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        listener.set_nonblocking(true).unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::from_std(listener).unwrap();
                serve(listener, state, async {
                    let _ = stopped.await;
                })
                .await
                .unwrap();
            });
        });
        Daemon { addr, alerts, stop: Some(stop), thread: Some(thread), _dir: dir }
    }

    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `cosma query ARGS` with no token in the environment.
fn cosma(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cosma"));
    c.arg("query").args(args).env_remove("COSMA_TOKEN");
    c
}

fn run(c: &mut Command) -> Output {
    c.output().expect("cosma runs")
}

fn ok_json(c: &mut Command) -> Value {
    let out = run(c);
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{c:?}: {}\n{stdout}\n{stderr}", out.status);
    serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{c:?}: {e}: {stdout}"))
}

fn fails(c: &mut Command) -> String {
    let out = run(c);
    assert!(!out.status.success(), "{c:?} should fail: {}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn query_prints_what_the_api_answers() {
    let d = Daemon::start(Some(TOKEN));
    let url = d.url();
    let with_token = |args: &[&str]| {
        let mut c = cosma(&["--url", &url, "--token", TOKEN]);
        c.args(args);
        c
    };

    // Health needs no token.
    let health = ok_json(&mut cosma(&["--url", &url, "health"]));
    assert_eq!((health["status"].as_str(), health["steps"].as_u64()), (Some("ok"), Some(9)), "{health}");

    let list = ok_json(&mut with_token(&["components"]));
    assert_eq!(list.as_array().unwrap().len(), 1, "{list}");
    assert_eq!(list[0]["name"], "rail");
    assert_eq!(list[0]["patches"], PATCHES);
    assert_eq!(list[0]["branches"], 2);

    // The token from the environment, the URL without a scheme.
    let alerts = ok_json(cosma(&["--url", &d.addr.to_string(), "alerts"]).env("COSMA_TOKEN", TOKEN));
    assert_eq!(alerts.as_array().unwrap().len(), 1, "{alerts}");
    assert_eq!(alerts[0]["run"], "run-b");
    assert_eq!(alerts[0]["window"], json!([2, 4]));

    let scores = ok_json(&mut with_token(&["scores", "rail"]));
    let patches = scores["patches"].as_array().unwrap();
    assert_eq!(patches.len(), PATCHES);
    assert_eq!(patches[4]["score"], 0.2);
    assert_eq!(patches[4]["centroid"].as_array().unwrap().len(), 3);

    let one = ok_json(&mut with_token(&["component", "rail"]));
    assert_eq!((one["faces"].as_u64(), one["vertices"].as_u64()), (Some(80), Some(42)), "{one}");
    let emb = ok_json(&mut with_token(&["embedding", "rail"]));
    assert_eq!(emb["runs"][0]["steps"], json!([0, 2, 4, 6]), "{emb}");

    // A component the daemon does not know: its own message.
    let err = fails(&mut with_token(&["component", "beam"]));
    assert!(err.contains(r#"unknown component "beam""#), "{err}");
    let err = fails(&mut with_token(&["scores", "beam"]));
    assert!(err.contains(r#"unknown component "beam""#), "{err}");

    // No token, or a wrong one.
    let err = fails(&mut cosma(&["--url", &url, "components"]));
    assert!(err.contains("the daemon wants a token: --token or COSMA_TOKEN"), "{err}");
    let err = fails(&mut cosma(&["--url", &url, "--token", "wrong", "components"]));
    assert!(err.contains("refused the token"), "{err}");

    // Tables.
    let out = run(&mut with_token(&["--table", "runs", "rail"]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3, "{text}");
    assert!(lines[0].starts_with("RUN    FINISHED  BRANCH  DISTANCE  STEPS"), "{text}");
    assert!(lines[1].starts_with("run-a  yes       0       0.50      4      0      6"), "{text}");
    let out = run(&mut with_token(&["components", "--table"]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.lines().nth(1).is_some_and(|l| l.starts_with("rail ")), "{text}");
    let out = run(&mut with_token(&["alerts", "--table"]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("2023-11-14 22:13:20  rail") && text.contains("run run-b falls"), "{text}");

    // The VTK file.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("rail.vtk");
    let out = run(&mut with_token(&["vtk", "rail", "-o", file.to_str().unwrap()]));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let vtk = std::fs::read_to_string(&file).unwrap();
    assert!(vtk.starts_with("# vtk DataFile") && vtk.contains("CELL_DATA 80"), "{vtk}");

    // Metrics as text.
    let out = run(&mut with_token(&["metrics"]));
    assert!(String::from_utf8_lossy(&out.stdout).lines().any(|l| l == "cosma_timesteps_ingested_total 9"));

    // `/failures` is newer than the rest of the API: an empty list here,
    // or, from a daemon without it, a clear message.
    let out = run(&mut with_token(&["failures"]));
    if out.status.success() {
        assert_eq!(serde_json::from_slice::<Value>(&out.stdout).unwrap(), json!([]));
    } else {
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("has no such endpoint"), "{err}");
    }
}

#[test]
fn query_remesh_posts_the_run_and_step_and_says_what_the_daemon_answered() {
    let d = Daemon::start(None);
    let url = d.url();
    // An unknown component: the daemon's 404, as a sentence.
    let err = fails(&mut cosma(&["--url", &url, "remesh", "nosuch", "--run", "run-001", "--step", "0"]));
    assert!(err.contains("nosuch"), "{err}");
    // A known one, on an API with no pipeline behind it: its 503, named.
    let err = fails(&mut cosma(&["--url", &url, "remesh", "rail", "--run", "run-001", "--step", "0"]));
    assert!(err.contains("POST /components/rail/remesh: HTTP 503"), "{err}");
    assert!(err.contains("not served by a running pipeline"), "{err}");
}

#[test]
fn query_takes_address_and_token_from_a_config_file() {
    let d = Daemon::start(Some(TOKEN));
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("cosma.toml");
    std::fs::write(&file, format!("[http]\naddress = \"{}\"\ntoken = \"{TOKEN}\"\n", d.addr)).unwrap();
    let list = ok_json(&mut cosma(&["--config", file.to_str().unwrap(), "components"]));
    assert_eq!(list[0]["name"], "rail");
    // --url wins over the file's address.
    let err = fails(&mut cosma(&["--config", file.to_str().unwrap(), "--url", "127.0.0.1:1", "health"]));
    assert!(err.contains("no cosma daemon at http://127.0.0.1:1"), "{err}");
}

#[test]
fn query_without_a_daemon_says_so() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let url = format!("http://127.0.0.1:{port}");
    let out = run(&mut cosma(&["--url", &url, "components"]));
    assert!(!out.status.success());
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim(), format!("cosma: no cosma daemon at {url} (is `cosma serve` running?)"));
}

#[test]
fn follow_prints_each_alert_as_it_comes() {
    let d = Daemon::start(None);
    let mut child =
        cosma(&["--url", &d.url(), "follow"]).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    // Lines of both pipes, read on threads so a silent child cannot hang
    // the test.
    let (tx, rx) = std::sync::mpsc::channel::<(bool, String)>();
    for (is_out, pipe) in [
        (true, Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>),
        (false, Box::new(child.stderr.take().unwrap())),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(pipe).lines().map_while(Result::ok) {
                let _ = tx.send((is_out, line));
            }
        });
    }
    let next = |what: &str| {
        rx.recv_timeout(Duration::from_secs(5)).unwrap_or_else(|_| panic!("no {what} from cosma query follow"))
    };
    let (is_out, line) = next("greeting");
    assert!(!is_out && line.starts_with("following the alerts of"), "{line}");
    for (id, run) in [(41, "run-c"), (42, "run-d")] {
        d.alerts.send(alert(id, run)).unwrap();
        let mut text = String::new();
        loop {
            let (is_out, line) = next("alert");
            assert!(is_out, "stderr: {line}");
            text.push_str(&line);
            text.push('\n');
            if line == "}" {
                break;
            }
        }
        let got: Alert = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
        assert_eq!(got, alert(id, run));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

/// An analysis record from the JSON the store keeps.
fn analysis(v: Value) -> AnalysisRecord {
    serde_json::from_value(v).unwrap()
}
