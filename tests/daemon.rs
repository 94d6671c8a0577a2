//! The daemon end to end, in-process: a simulated solver writes runs step
//! by step (temporary names, renames, run markers) into a watched root;
//! every timestep is stored exactly once, also across a restart, and a run
//! that dents where no earlier run did raises an alert that names the
//! dented patches.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::mesh::io::write_mesh;
use cosma::store::Store;
use crash::{Campaign, CampaignSpec};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const STEPS: usize = 8;

fn config(root: &Path, store: &Path) -> Config {
    config_with(root, store, "")
}

/// [`config`] with more TOML appended (top-level tables such as
/// `[[webhooks]]`).
fn config_with(root: &Path, store: &Path, extra: &str) -> Config {
    common::daemon_config(root, store, "", "min_runs = 4", extra)
}

/// Writes run `src_run` of `campaign` as `<root>/<name>/rail/step-NNN.obj`
/// the way a solver with rename-on-close does, then the run marker.
fn write_run(root: &Path, name: &str, campaign: &Campaign, src_run: usize) {
    common::write_steps(root, name, 0..STEPS, true, |step| campaign.mesh(src_run, 0, step));
}

use common::wait_for;

use common::get;

#[test]
fn daemon_ingests_every_step_once_and_alerts_on_a_new_branch() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let spec = |branches| CampaignSpec { runs: 6, steps: STEPS, seed: 4, branches, vertices: 1500 };
    // Same seed, same mesh: one campaign without the instability, one with.
    let plain = Campaign::new(&spec(1)).unwrap();
    let dented = Campaign::new(&spec(2)).unwrap();
    // Two runs finished before the daemon starts: the start-up scan finds them.
    write_run(&root, "run-a", &plain, 0);
    write_run(&root, "run-b", &plain, 1);

    // A webhook receiver: every POST body it gets goes to `hooks`.
    let hook = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let hook_url = format!("http://{}/cosma", hook.local_addr().unwrap());
    let (hooks_tx, hooks) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        use std::io::{BufRead, BufReader, Read, Write};
        for conn in hook.incoming() {
            let Ok(mut conn) = conn else { return };
            let mut reader = BufReader::new(conn.try_clone().unwrap());
            let mut length = 0;
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                    break;
                }
                if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
                    length = v.trim().parse().unwrap_or(0);
                }
            }
            let mut body = vec![0; length];
            let _ = reader.read_exact(&mut body);
            let _ = conn.write_all(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\nconnection: close\r\n\r\n");
            let _ = hooks_tx.send(String::from_utf8_lossy(&body).into_owned());
        }
    });
    let cfg = config_with(&root, &store_path, &format!("[[webhooks]]\nurl = \"{hook_url}\"\ntimeout_ms = 2000\n"));
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let (r2, cfg2) = (reports.clone(), cfg.clone());
    let service = std::thread::spawn(move || {
        serve(&cfg2, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap()
    });
    let finished =
        |n: usize| move |r: &[Report]| r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() >= n;
    wait_for(&reports, "the two scanned runs", Duration::from_secs(120), finished(2));
    // Three more like them while the daemon runs, then one that dents.
    for (name, run) in [("run-c", 2), ("run-d", 3), ("run-e", 4)] {
        write_run(&root, name, &plain, run);
    }
    wait_for(&reports, "five runs", Duration::from_secs(120), finished(5));
    write_run(&root, "run-z", &dented, 5);
    wait_for(&reports, "six runs", Duration::from_secs(120), finished(6));
    // The API answers while the daemon runs.
    let address = common::api_address(&reports);
    let (status, body) = get(address, "/alerts");
    assert!(status.contains("200"), "{status}");
    assert!(body.contains("run-z"), "{body}");
    let (status, body) = get(address, "/components/rail/runs");
    assert!(status.contains("200") && body.contains("run-e"), "{status} {body}");
    // The alert reached the webhook, as JSON with the run and its patches.
    let posted = hooks.recv_timeout(Duration::from_secs(30)).expect("the webhook got the alert");
    let posted: serde_json::Value = serde_json::from_str(&posted).unwrap();
    assert_eq!(posted["event"], "alert", "{posted}");
    assert_eq!((posted["alert"]["component"].as_str(), posted["alert"]["run"].as_str()), (Some("rail"), Some("run-z")));
    assert!(!posted["alert"]["patches"].as_array().unwrap().is_empty(), "{posted}");
    // Raised while run-z ran, the alert is settled when it finished: a
    // second event, the same alert confirmed.
    let mut events = 1;
    if posted["alert"]["early"] == true {
        let settled = hooks.recv_timeout(Duration::from_secs(30)).expect("the webhook got the settled alert");
        let settled: serde_json::Value = serde_json::from_str(&settled).unwrap();
        assert_eq!(settled["alert"]["id"], posted["alert"]["id"], "{settled}");
        assert_eq!(settled["alert"]["status"], "confirmed", "{settled}");
        events += 1;
    }
    let (_, metrics) = get(address, "/metrics");
    assert!(metrics.contains(&format!("cosma_timesteps_ingested_total {}", 6 * STEPS)), "{metrics}");
    // Counted once the notifier has read the answer, just after the POST.
    let t = Instant::now();
    let mut metrics = metrics;
    let delivered = format!("cosma_webhook_delivered_total {events}\n");
    while !metrics.contains(&delivered) && t.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(50));
        metrics = get(address, "/metrics").1;
    }
    assert!(metrics.contains(&delivered), "{metrics}");
    stop_tx.send(()).unwrap();
    let summary = service.join().unwrap();
    assert_eq!(summary.ingested, 6 * STEPS as u64, "{summary:?}");
    assert_eq!((summary.failed, summary.duplicates), (0, 0), "{:#?}", reports.lock().unwrap());
    assert_eq!(summary.runs_finished, 6);
    assert_eq!(summary.alerts, 1, "{summary:?}");
    // The component was remeshed once.
    let remeshed =
        reports.lock().unwrap().iter().filter(|r| matches!(r, Report::ComponentReady { remeshed: true, .. })).count();
    assert_eq!(remeshed, 1);

    // What the store holds: every step, the alert with its patches.
    {
        let store = Store::open(&store_path).unwrap();
        assert_eq!(store.num_steps(), 6 * STEPS);
        let alerts = store.alerts().unwrap();
        assert_eq!(alerts.len(), 1);
        let a = &alerts[0];
        assert_eq!((a.component.as_str(), a.run.as_str()), ("rail", "run-z"));
        eprintln!("alert: {}", a.message);
        // The dent is on the y = -0.03 wall around x = 0.18 (the truth's region).
        let region = dented.truth().components[0].region.clone().unwrap();
        let (p, c, _) = a.patches[0];
        assert!(region.distance(c) < region.influence, "patch {p} at {c:?} is far from the dent");
        // From the first state outside every branch: to the last (an
        // alert at the run's end), or to the state that made the early
        // alert, before the last, confirmed at the end.
        assert!(a.window[0] >= 1, "{:?}", a.window);
        if a.early {
            assert!(a.window[1] < STEPS as u64 - 1, "{a:?}");
            assert_eq!(a.status, cosma::store::AlertStatus::Confirmed, "{a:?}");
        } else {
            assert_eq!(a.window[1], STEPS as u64 - 1, "{a:?}");
        }
        assert!(store.analysis("rail").unwrap().is_some());
    }

    // Restart on the same store and files: nothing is ingested again.
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let r2 = reports.clone();
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap()
    });
    std::thread::sleep(Duration::from_secs(3));
    stop_tx.send(()).unwrap();
    let summary = service.join().unwrap();
    assert_eq!((summary.ingested, summary.duplicates, summary.failed), (0, 0, 0), "{:#?}", reports.lock().unwrap());
}

/// Polls `/failures` until it lists `n` files (the desk records a failure
/// just after the pipeline reports it).
fn failures(address: std::net::SocketAddr, n: usize) -> Vec<serde_json::Value> {
    let t = Instant::now();
    loop {
        let (_, body) = get(address, "/failures");
        let list: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap_or_default();
        if list.len() >= n || t.elapsed() > Duration::from_secs(30) {
            return list;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn bad_files_are_recorded_with_their_error_and_ingest_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let campaign =
        Campaign::new(&CampaignSpec { runs: 2, steps: STEPS, seed: 4, branches: 1, vertices: 1500 }).unwrap();
    // The reference run first, so the component exists before the bad files.
    write_run(&root, "run-a", &campaign, 0);
    let cfg = config(&root, &store_path);
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let r2 = reports.clone();
    let counters = Arc::new(Counters::default());
    let c2 = counters.clone();
    let service =
        std::thread::spawn(move || serve(&cfg, stop_rx, c2, move |r| r2.lock().unwrap().push(r.clone())).unwrap());
    let finished =
        |n: usize| move |r: &[Report]| r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() >= n;
    wait_for(&reports, "the reference run", Duration::from_secs(120), finished(1));

    // Run b: good steps with three bad ones among them.
    let rail = root.join("run-b").join("rail");
    std::fs::create_dir_all(&rail).unwrap();
    let publish = |name: &str, bytes: &[u8]| {
        let tmp = rail.join(format!(".{name}.tmp"));
        std::fs::write(&tmp, bytes).unwrap();
        std::fs::rename(&tmp, rail.join(name)).unwrap();
    };
    let good = |step: usize| {
        let tmp = dir.path().join("good.obj");
        write_mesh(&tmp, &campaign.mesh(1, 0, step), None).unwrap();
        std::fs::read(&tmp).unwrap()
    };
    for step in 0..STEPS {
        let bytes = good(step);
        match step {
            // Cut in the middle of the face list.
            2 => publish("step-002.obj", &bytes[..bytes.len() * 3 / 4]),
            // Not a mesh at all.
            4 => publish("step-004.obj", b"\x00\x01garbage \xff\xfe\nv 1 2\nf 1 2 3 4 5\n"),
            // A valid mesh of another size: the first 100 vertices' faces.
            6 => {
                let mut m = campaign.mesh(1, 0, step);
                m.faces.retain(|f| f.iter().all(|&v| v < 100));
                m.positions.truncate(100);
                let tmp = dir.path().join("small.obj");
                write_mesh(&tmp, &m, None).unwrap();
                publish("step-006.obj", &std::fs::read(&tmp).unwrap());
            }
            _ => publish(&format!("step-{step:03}.obj"), &bytes),
        }
    }
    std::fs::write(root.join("run-b").join("DONE"), b"").unwrap();
    wait_for(&reports, "run b", Duration::from_secs(120), finished(2));

    let address = common::api_address(&reports);
    let list = failures(address, 3);
    let by_step = |s: &str| {
        list.iter()
            .find(|f| f["path"].as_str().is_some_and(|p| p.ends_with(s)))
            .unwrap_or_else(|| panic!("{s} not in /failures: {list:#?}"))["error"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(list.len(), 3, "{list:#?}");
    eprintln!("{}", serde_json::to_string_pretty(&list).unwrap());
    // Each error names the file's problem: where it broke, or what does not fit.
    // A cut OBJ may still parse (it ends on a whole line): then the face
    // list no longer fits the component.
    let truncated = by_step("step-002.obj");
    assert!(truncated.contains("line") || truncated.contains("face"), "{truncated}");
    let garbage = by_step("step-004.obj");
    assert!(garbage.contains("line"), "{garbage}");
    let small = by_step("step-006.obj");
    assert!(small.contains("100") && small.contains("vert"), "{small}");
    for f in &list {
        assert_eq!(f["count"], 1, "{f}");
    }
    let (_, metrics) = get(address, "/metrics");
    for line in [
        format!("cosma_timesteps_ingested_total {}", 2 * STEPS - 3),
        "cosma_timesteps_failed_total 3".to_string(),
        format!("cosma_ingest_latency_seconds_count {}", 2 * STEPS - 3),
        format!("cosma_encode_seconds_count {}", 2 * STEPS - 3),
        "cosma_analysis_seconds_count 2".to_string(),
        "cosma_queue_depth{queue=\"parse\"} ".to_string(),
        "# TYPE cosma_ingest_latency_seconds histogram".to_string(),
    ] {
        assert!(metrics.lines().any(|l| l.starts_with(&line)), "no {line:?} in\n{metrics}");
    }
    stop_tx.send(()).unwrap();
    let summary = service.join().unwrap();
    assert_eq!((summary.ingested, summary.failed), (2 * STEPS as u64 - 3, 3), "{:#?}", reports.lock().unwrap());
    let store = Store::open(&store_path).unwrap();
    assert_eq!(store.count_steps("rail", "run-b").unwrap(), STEPS - 3);
    assert_eq!(store.failures().unwrap().len(), 3);
}
