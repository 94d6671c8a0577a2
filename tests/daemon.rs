//! The daemon end to end, in-process: a simulated solver writes runs step
//! by step (temporary names, renames, run markers) into a watched root;
//! every timestep is stored exactly once, also across a restart, and a run
//! that dents where no earlier run did raises an alert that names the
//! dented patches.

use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::{serve, Counters};
use cosma::example::crash::{Campaign, CampaignSpec};
use cosma::mesh::io::write_mesh;
use cosma::store::Store;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const STEPS: usize = 8;

fn config(root: &Path, store: &Path) -> Config {
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let text = format!(
        r#"
[watch]
roots = ["{}"]
debounce_ms = 100
[runs]
finished = "marker"
marker = "DONE"
[model]
path = "{model}"
batch = 8
[remesh]
base_faces = 40
[analysis]
min_runs = 4
[store]
path = "{}"
[http]
address = "127.0.0.1:0"
"#,
        root.display(),
        store.display()
    );
    Config::from_toml_str(&text, "test config").unwrap()
}

/// Writes run `src_run` of `campaign` as `<root>/<name>/rail/step-NNN.obj`
/// the way a solver with rename-on-close does, then the run marker.
fn write_run(root: &Path, name: &str, campaign: &Campaign, src_run: usize) {
    let dir = root.join(name).join("rail");
    std::fs::create_dir_all(&dir).unwrap();
    for step in 0..STEPS {
        let tmp = dir.join(format!(".step-{step:03}.obj"));
        write_mesh(&tmp, &campaign.mesh(src_run, 0, step), None).unwrap();
        std::fs::rename(&tmp, dir.join(format!("step-{step:03}.obj"))).unwrap();
    }
    std::fs::write(root.join(name).join("DONE"), b"").unwrap();
}

fn wait_for(reports: &Mutex<Vec<Report>>, what: &str, deadline: Duration, done: impl Fn(&[Report]) -> bool) {
    let t = Instant::now();
    while !done(&reports.lock().unwrap()) {
        assert!(t.elapsed() < deadline, "timed out waiting for {what}: {:#?}", reports.lock().unwrap());
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A plain HTTP/1.1 GET: (status line, body).
fn get(address: std::net::SocketAddr, path: &str) -> (String, String) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(address).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: cosma\r\nConnection: close\r\n\r\n").unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let status = text.lines().next().unwrap_or_default().to_string();
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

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

    let cfg = config(&root, &store_path);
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
    let address = reports
        .lock()
        .unwrap()
        .iter()
        .find_map(|r| if let Report::Listening { address } = r { Some(*address) } else { None })
        .expect("the API reported its address");
    let (status, body) = get(address, "/alerts");
    assert!(status.contains("200"), "{status}");
    assert!(body.contains("run-z"), "{body}");
    let (status, body) = get(address, "/components/rail/runs");
    assert!(status.contains("200") && body.contains("run-e"), "{status} {body}");
    let (_, metrics) = get(address, "/metrics");
    assert!(metrics.contains(&format!("cosma_timesteps_ingested_total {}", 6 * STEPS)), "{metrics}");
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
        assert!(a.window[0] >= 1 && a.window[1] == STEPS as u64 - 1, "{:?}", a.window);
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
