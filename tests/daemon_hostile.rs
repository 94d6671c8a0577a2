//! The daemon against hostile or careless roots, in-process: a run name
//! used under two roots is a recorded failure, not a silent drop, and a
//! failure never quotes more of a file than a short escaped excerpt.

mod common;

use cosma::api::metrics::Counters;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

type Reports = Arc<Mutex<Vec<Report>>>;

/// Starts the daemon on `cfg`; the reports go into the returned list.
fn start(cfg: cosma::config::Config) -> (Reports, crossbeam::channel::Sender<()>, std::thread::JoinHandle<()>) {
    let reports: Reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let r2 = reports.clone();
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap();
    });
    (reports, stop_tx, service)
}

fn failed(reports: &[Report], path: &Path) -> Option<String> {
    reports.iter().find_map(|r| match r {
        Report::Failed { path: p, error } if p == path => Some(error.clone()),
        _ => None,
    })
}

/// `/failures` as (path, error) pairs.
fn served_failures(reports: &Reports) -> Vec<(PathBuf, String)> {
    let (status, body) = common::get(common::api_address(reports), "/failures");
    assert!(status.contains("200"), "{status} {body}");
    let all: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap();
    all.iter().map(|f| (PathBuf::from(f["path"].as_str().unwrap()), f["error"].as_str().unwrap().to_string())).collect()
}

#[test]
fn two_roots_with_the_same_run_name_are_a_recorded_failure_not_a_silent_drop() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, store) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("store"));
    for root in [&a, &b] {
        std::fs::create_dir_all(root.join("shared-name/rail")).unwrap();
        std::fs::write(root.join("shared-name/rail/step-000.obj"), b"not a mesh\n").unwrap();
    }
    let (a, b) = (a.canonicalize().unwrap(), b.canonicalize().unwrap());
    // daemon_config's, with both roots.
    let mut cfg = common::daemon_config(&a, &store, "", "", "");
    cfg.watch.roots = vec![b.clone(), a.clone()];
    let (reports, stop, service) = start(cfg);
    let refused = b.join("shared-name");
    common::wait_for(&reports, "the refused run", Duration::from_secs(120), |r| failed(r, &refused).is_some());
    let error = failed(&reports.lock().unwrap(), &refused).unwrap();
    assert!(error.contains("shared-name") && error.contains("unique"), "{error}");
    // The first root's file went its own way (here: a parse failure);
    // the second root's never reached the pipeline.
    let second = b.join("shared-name/rail/step-000.obj");
    common::wait_for(&reports, "the first root's step", Duration::from_secs(60), |r| {
        failed(r, &a.join("shared-name/rail/step-000.obj")).is_some()
    });
    std::thread::sleep(Duration::from_millis(500));
    assert!(failed(&reports.lock().unwrap(), &second).is_none());
    assert!(!reports.lock().unwrap().iter().any(|r| matches!(r, Report::Duplicate { .. })), "no silent drop");
    let served = served_failures(&reports);
    assert!(served.iter().any(|(p, _)| *p == refused), "{served:?}");
    drop(stop);
    service.join().unwrap();
}

#[cfg(unix)]
#[test]
fn failures_never_quote_more_than_an_escaped_excerpt() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    // Garbage inside the root (a hidden name: never a timestep itself),
    // reached through a link that stays inside, so it is followed and parsed.
    let secret = format!("v SECRET-{}\u{1b}]0;owned\u{7}\u{1b}[2J 0 0\n", "x".repeat(600));
    std::fs::write(root.join(".secret"), &secret).unwrap();
    std::os::unix::fs::symlink(root.join(".secret"), root.join("r1/rail/step-001.obj")).unwrap();
    // Outside the root: not followed, never read.
    std::fs::write(dir.path().join("passwd"), "root:x:0:0:OUTSIDE-SECRET:/root:/bin/sh\n").unwrap();
    std::os::unix::fs::symlink(dir.path().join("passwd"), root.join("r1/rail/step-098.obj")).unwrap();
    let root = root.canonicalize().unwrap();
    let (reports, stop, service) = start(common::daemon_config(&root, &store, "", "", ""));
    let link = root.join("r1/rail/step-001.obj");
    common::wait_for(&reports, "the garbage step's failure", Duration::from_secs(120), |r| failed(r, &link).is_some());
    let error = failed(&reports.lock().unwrap(), &link).unwrap();
    let served = served_failures(&reports);
    let (_, served_error) = served.iter().find(|(p, _)| *p == link).expect("served").clone();
    for e in [&error, &served_error] {
        assert!(e.chars().count() <= cosma::source::FAILURE_CHARS, "{} chars: {e}", e.chars().count());
        assert!(!e.chars().any(char::is_control), "control characters are escaped: {e:?}");
        assert!(!e.contains(&"x".repeat(300)), "the line is not quoted whole: {e}");
    }
    assert!(!served.iter().any(|(p, e)| p.ends_with("step-098.obj") || e.contains("OUTSIDE-SECRET")), "{served:?}");
    assert!(reports.lock().unwrap().iter().any(|r| matches!(
        r,
        Report::Problem { path, message } if path.ends_with("step-098.obj") && message.contains("not followed")
    )));
    drop(stop);
    service.join().unwrap();
}
