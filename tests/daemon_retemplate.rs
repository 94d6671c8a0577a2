//! The operator's new template end to end (issue 20, item 4): a wrong
//! first run decides a component's template, a valid run of other
//! connectivity is then refused as a new variant, and the operator
//! replaces the template from that run's step 0 through the API, keeping
//! the runs. Also: the API's answers to an unknown component and to a
//! missing token, and the command line's refusal of a store a daemon
//! holds.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use common::{api_address, run_failures as failures, wait_for, write_steps};
use cosma::api::metrics::Counters;
use cosma::api::types::{Failure, Retemplated};
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::{serve, Summary};
use cosma::store::Store;
use crash::{Campaign, CampaignSpec};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const STEPS: usize = 4;

const TOKEN: &str = "s3cret-operator";

type Reports = Arc<Mutex<Vec<Report>>>;
type Service = (std::thread::JoinHandle<Summary>, crossbeam::channel::Sender<()>);

fn start(cfg: &Config, reports: &Reports) -> Service {
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let (r2, cfg) = (reports.clone(), cfg.clone());
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap()
    });
    wait_for(reports, "the API", Duration::from_secs(60), |r| r.iter().any(|x| matches!(x, Report::Listening { .. })));
    (service, stop_tx)
}

fn completed(r: &[Report], run: &str) -> usize {
    r.iter().filter(|x| matches!(x, Report::RunComplete { run: n, .. } if n == run)).count()
}

/// A plain HTTP/1.1 request to the daemon's API: (status, body).
fn request(address: SocketAddr, method: &str, path: &str, body: &str, token: Option<&str>) -> (u16, String) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(address).unwrap();
    let auth = token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: cosma\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let status = text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

/// `/failures` counts of the files of `run`.
fn failure_counts(address: SocketAddr, run: &str) -> Vec<u32> {
    let (status, body) = request(address, "GET", "/failures", "", None);
    assert_eq!(status, 200, "{body}");
    let all: Vec<Failure> = serde_json::from_str(&body).unwrap();
    let dir = format!("/{run}/");
    all.iter().filter(|f| f.path.to_string_lossy().contains(&dir)).map(|f| f.count as u32).collect()
}

#[test]
fn a_bad_first_step_template_can_be_replaced_from_a_chosen_run_and_step_keeping_the_runs() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let plain = Campaign::new(&CampaignSpec { runs: 3, steps: STEPS, seed: 4, branches: 1, vertices: 1500 }).unwrap();
    // The same rail meshed again: what a valid later run brings.
    let other = plain.remeshed(40);
    // run-a, the first the daemon sees: a badly wrong rail, half as long
    // again, on the plain mesh. It becomes the template.
    let wrong = |step| {
        let mut m = plain.mesh(0, 0, step);
        m.positions.iter_mut().for_each(|p| p[0] *= 1.5);
        m
    };
    let cfg = common::daemon_config(&root, &store_path, "variant_tolerance = 0.01", "min_runs = 1000", "");
    let reports: Reports = Arc::new(Mutex::new(Vec::new()));
    write_steps(&root, "run-a", 0..1, false, wrong);
    let (service, stop) = start(&cfg, &reports);
    let address = api_address(&reports);
    let ready = |r: &[Report]| r.iter().any(|x| matches!(x, Report::ComponentReady { remeshed: true, .. }));
    wait_for(&reports, "the rail remeshed", Duration::from_secs(120), ready);
    write_steps(&root, "run-a", 1..STEPS, true, wrong);
    // run-c: a valid rail on the template's mesh: stored (the connectivity
    // fits), under a template of the wrong shape.
    write_steps(&root, "run-c", 0..STEPS, true, |s| plain.mesh(2, 0, s));
    // run-b: a valid rail meshed again: measured against the wrong template
    // and refused.
    write_steps(&root, "run-b", 0..STEPS, true, |s| other.mesh(1, 0, s));
    let refused =
        |r: &[Report]| completed(r, "run-a") == 1 && completed(r, "run-c") == 1 && failures(r, "run-b").len() == STEPS;
    wait_for(&reports, "run-b refused", Duration::from_secs(300), refused);
    for e in failures(&reports.lock().unwrap(), "run-b") {
        assert!(e.starts_with("run run-b of component rail is a new variant"), "{e}");
    }
    assert_eq!(failure_counts(address, "run-b"), vec![1; STEPS]);

    // The operator: a new template from run-b's step 0.
    let seen = reports.lock().unwrap().len();
    let (status, body) = request(address, "POST", "/components/rail/remesh", r#"{"run": "run-b", "step": 0}"#, None);
    assert!(status == 200 || status == 202, "{status} {body}");
    let done = |r: &[Report]| r.iter().any(|x| matches!(x, Report::Retemplated(_))) && completed(r, "run-b") == 1;
    wait_for(&reports, "the new template and run-b through", Duration::from_secs(300), done);
    let r = reports.lock().unwrap().clone();
    let report: Retemplated =
        r.iter().find_map(|x| if let Report::Retemplated(t) = x { Some(t.clone()) } else { None }).unwrap();
    eprintln!("{report:#?}");
    if status == 200 {
        assert_eq!(serde_json::from_str::<Retemplated>(&body).unwrap(), report);
    }
    assert_eq!((report.run.as_str(), report.step), ("run-b", 0));
    assert!(report.reference.ends_with("run-b/rail/step-000.obj"), "{report:?}");
    // run-c is the same rail: mapped onto the new template and encoded
    // again. run-a's wrong rail does not fit it: its steps are dropped and
    // said so. run-b's refused steps are read again.
    assert_eq!(report.reencoded, STEPS, "{report:?}");
    assert_eq!(report.variants, 1, "{report:?}");
    assert_eq!(report.dropped, STEPS, "{report:?}");
    assert!(report.dropped_first.iter().all(|d| d.run == "run-a" && d.error.contains("new variant")), "{report:?}");
    assert_eq!(report.retried, STEPS, "{report:?}");
    // Nothing of run-b failed after the new template, and /failures no
    // longer grows for it (a second look a while later).
    assert!(failures(&r[seen..], "run-b").is_empty(), "{:#?}", &r[seen..]);
    std::thread::sleep(Duration::from_secs(1));
    assert_eq!(failure_counts(address, "run-b"), vec![1; STEPS]);
    let (status, body) = request(address, "GET", "/components/rail", "", None);
    assert_eq!(status, 200, "{body}");
    assert!(body.contains("run-b/rail/step-000.obj"), "{body}");

    stop.send(()).unwrap();
    service.join().unwrap();
    let store = Store::open(&store_path).unwrap();
    let count = |run| store.count_steps("rail", run).unwrap();
    assert_eq!([count("run-a"), count("run-b"), count("run-c")], [0, STEPS, STEPS]);
    // The runs are kept, finished, in their order.
    let runs = store.runs("rail").unwrap();
    let names: Vec<&str> = runs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["run-a", "run-b", "run-c"]);
    assert!(runs.iter().all(|r| r.finished), "{runs:?}");
    // run-c's steps keep their sources, and its rail is mapped through the
    // one variant stored under the new template.
    let c = store.steps("rail", "run-c").unwrap();
    assert!(c.iter().all(|(s, rec)| rec.source.ends_with(format!("run-c/rail/step-{s:03}.obj"))), "{c:?}");
    let variants = store.variants("rail").unwrap();
    assert_eq!(variants.len(), 1);
    assert_eq!(variants[0].run, "run-c");
    assert!(store.component("rail").unwrap().unwrap().reference.ends_with("run-b/rail/step-000.obj"));
}

/// A daemon on an empty root; `http` is more keys of `[http]`.
fn idle_daemon(dir: &Path, http: &str) -> (Config, Reports, Service) {
    let (root, store_path) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let cfg = common::daemon_config(&root, &store_path, "", "", http);
    let reports: Reports = Arc::new(Mutex::new(Vec::new()));
    let service = start(&cfg, &reports);
    (cfg, reports, service)
}

#[test]
fn retemplate_of_an_unknown_component_is_404() {
    let dir = tempfile::tempdir().unwrap();
    let (_, reports, (service, stop)) = idle_daemon(dir.path(), "");
    let address = api_address(&reports);
    let (status, body) = request(address, "POST", "/components/beam/remesh", r#"{"run": "r", "step": 0}"#, None);
    assert_eq!(status, 404, "{body}");
    assert!(body.contains("unknown component") && body.contains("beam"), "{body}");
    stop.send(()).unwrap();
    service.join().unwrap();
}

#[test]
fn retemplate_needs_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let (_, reports, (service, stop)) = idle_daemon(dir.path(), &format!("token = \"{TOKEN}\""));
    let address = api_address(&reports);
    let body = r#"{"run": "r", "step": 0}"#;
    for token in [None, Some("wrong")] {
        let (status, answer) = request(address, "POST", "/components/rail/remesh", body, token);
        assert_eq!(status, 401, "{token:?}: {answer}");
    }
    // With the token the request gets through to the component's lookup.
    let (status, answer) = request(address, "POST", "/components/rail/remesh", body, Some(TOKEN));
    assert_eq!(status, 404, "{answer}");
    stop.send(()).unwrap();
    service.join().unwrap();
}

#[test]
fn the_cli_retemplate_refuses_a_store_held_by_a_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, _, (service, stop)) = idle_daemon(dir.path(), "");
    let file = dir.path().join("cosma.toml");
    std::fs::write(&file, cfg.to_toml()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cosma"))
        .args(["retemplate", "rail", "--run", "run-b", "--step", "0", "--config"])
        .arg(&file)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("is in use by another cosma process"), "{stderr}");
    assert!(stderr.contains("`cosma query remesh rail --run run-b --step 0`"), "{stderr}");
    assert!(stderr.contains("POST /components/rail/remesh"), "{stderr}");
    assert!(!stderr.contains("WouldBlock") && !stderr.contains("panicked"), "{stderr}");
    stop.send(()).unwrap();
    service.join().unwrap();
}
