//! The daemon's bounds on what it reads, in-process: a file over the
//! per-file limit is refused by its size before it is read, a FIFO or a
//! device is refused instead of read for ever (by the daemon and by
//! `cosma inspect`), and a file that failed is not read again at a restart
//! unless it changed.

mod common;

use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

type Reports = Arc<Mutex<Vec<Report>>>;

/// One daemon at a time in this file: the memory test reads the process's
/// peak resident size, which another daemon starting beside it would raise.
static ONE_DAEMON: Mutex<()> = Mutex::new(());

fn one_daemon() -> MutexGuard<'static, ()> {
    ONE_DAEMON.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running in-process daemon: its reports, its stop signal, its thread.
struct Daemon {
    reports: Reports,
    stop: crossbeam::channel::Sender<()>,
    thread: std::thread::JoinHandle<()>,
}

impl Daemon {
    fn start(cfg: Config) -> Daemon {
        let reports: Reports = Arc::new(Mutex::new(Vec::new()));
        let (stop, stop_rx) = crossbeam::channel::bounded::<()>(1);
        let r2 = reports.clone();
        let thread = std::thread::spawn(move || {
            serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap();
        });
        let daemon = Daemon { reports, stop, thread };
        daemon.wait("the API", |r| r.iter().any(|r| matches!(r, Report::Listening { .. })));
        daemon
    }

    fn wait(&self, what: &str, done: impl Fn(&[Report]) -> bool) {
        common::wait_for(&self.reports, what, Duration::from_secs(120), done);
    }

    fn reports(&self) -> Vec<Report> {
        self.reports.lock().unwrap().clone()
    }

    fn stop(self) {
        drop(self.stop);
        self.thread.join().unwrap();
    }
}

/// The errors the daemon reported for `path`.
fn failures_of(reports: &[Report], path: &Path) -> Vec<String> {
    reports
        .iter()
        .filter_map(|r| match r {
            Report::Failed { path: p, error } if p == path => Some(error.clone()),
            _ => None,
        })
        .collect()
}

/// Writes `bytes` to `path` the way a solver with rename-on-close does.
fn publish(path: &Path, bytes: &[u8]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let tmp = path.with_file_name(format!(".{}.tmp", path.file_name().unwrap().to_str().unwrap()));
    std::fs::write(&tmp, bytes).unwrap();
    std::fs::rename(&tmp, path).unwrap();
}

/// A watched root and a store in a fresh temporary directory.
fn dirs() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (root, store) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let root = root.canonicalize().unwrap();
    (dir, root, store)
}

/// The process's peak resident size so far, in bytes (Linux).
fn peak_resident() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

#[cfg(target_os = "linux")]
#[test]
fn an_oversized_file_is_refused_before_it_is_read() {
    let _one = one_daemon();
    let (_dir, root, store) = dirs();
    let mut cfg = common::daemon_config(&root, &store, "", "", "");
    cfg.watch.max_file_bytes = 1 << 20;
    let daemon = Daemon::start(cfg);
    // Sparse: 512 MiB that take no disk and no memory unless read.
    let big = root.join("r1/rail/step-000.obj");
    std::fs::create_dir_all(big.parent().unwrap()).unwrap();
    let tmp = big.with_file_name(".step-000.obj.tmp");
    std::fs::File::create(&tmp).unwrap().set_len(512 << 20).unwrap();
    let before = peak_resident();
    std::fs::rename(&tmp, &big).unwrap();
    daemon.wait("the oversized file's failure", |r| !failures_of(r, &big).is_empty());
    let grown = peak_resident().saturating_sub(before);
    let error = failures_of(&daemon.reports(), &big).remove(0);
    assert_eq!(
        error,
        format!(
            "{}: 536870912 bytes, more than the limit of 1048576 bytes (watch.max_file_mb = 1): not read",
            big.display()
        )
    );
    assert!(grown < 64 << 20, "the daemon's peak grew by {} MiB: the file was read", grown >> 20);
    daemon.stop();
}

#[cfg(unix)]
#[test]
fn a_fifo_or_device_file_is_refused_not_read_forever() {
    let (_dir, root, store) = dirs();
    let fifo = root.join("r1/rail/step-000.obj");
    std::fs::create_dir_all(fifo.parent().unwrap()).unwrap();
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: a valid NUL-terminated path; mkfifo has no other effect.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0, "mkfifo");
    let zero = root.join("zero.obj");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();

    // The readers refuse both at once, in a thread that would otherwise
    // wait for a writer (FIFO) or read for ever (/dev/zero).
    let (tx, rx) = std::sync::mpsc::channel();
    for path in [fifo.clone(), zero.clone()] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            let _ = tx.send(cosma::mesh::io::read_mesh(&path).map(|_| ()).map_err(|e| e.to_string()));
        });
    }
    let mut errors: Vec<String> =
        (0..2).map(|_| rx.recv_timeout(Duration::from_secs(10)).expect("a reader is stuck").unwrap_err()).collect();
    errors.sort();
    assert_eq!(
        errors,
        [
            format!("{}: a FIFO (named pipe), not a regular file: not read", fifo.display()),
            format!("{}: a character device, not a regular file: not read", zero.display()),
        ]
    );

    // The daemon says so once, and goes on with the next file.
    let _one = one_daemon();
    let daemon = Daemon::start(common::daemon_config(&root, &store, "", "", ""));
    let garbage = root.join("r1/rail/step-001.obj");
    publish(&garbage, b"not a mesh\n");
    // A recorded failure (it is listed in /failures), in the watcher's
    // words: a reader's would start with the path.
    daemon.wait("the FIFO's failure", |r| !failures_of(r, &fifo).is_empty());
    daemon.wait("the next file", |r| !failures_of(r, &garbage).is_empty());
    let said = failures_of(&daemon.reports(), &fifo);
    assert_eq!(said, ["a FIFO (named pipe), not a regular file: not read"], "once, never handed to a reader");
    daemon.stop();
}

#[cfg(unix)]
#[test]
fn cosma_inspect_refuses_dev_zero() {
    let dir = tempfile::tempdir().unwrap();
    let zero = dir.path().join("zero.obj");
    std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_cosma"))
        .arg("inspect")
        .arg(&zero)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // It answers at once; reading /dev/zero would grow by a GB a second.
    let t = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > Duration::from_secs(5) {
            child.kill().unwrap();
            panic!("cosma inspect is still reading {} after 5 s", zero.display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("{}: a character device, not a regular file: not read", zero.display())),
        "{stderr}"
    );
}

#[test]
fn a_failed_file_is_not_read_again_at_restart_unless_it_changes() {
    let _one = one_daemon();
    let (_dir, root, store) = dirs();
    let cfg = common::daemon_config(&root, &store, "", "", "");
    let bad = root.join("r1/rail/step-000.obj");
    publish(&bad, b"not a mesh\n");
    let daemon = Daemon::start(cfg.clone());
    daemon.wait("the bad file's failure", |r| !failures_of(r, &bad).is_empty());
    daemon.stop();

    // While it is down, another bad file comes: the restart's scan finds
    // both, and reports them in key order, so once the new one failed the
    // old one would have been read too.
    let later = root.join("r1/rail/step-001.obj");
    publish(&later, b"not a mesh either\n");
    let daemon = Daemon::start(cfg.clone());
    daemon.wait("the new file's failure", |r| !failures_of(r, &later).is_empty());
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(failures_of(&daemon.reports(), &bad), Vec::<String>::new(), "read again though unchanged");
    let served = failures(&daemon.reports);
    let record = served.iter().find(|f| f["path"] == bad.to_str().unwrap()).expect("still in /failures");
    assert_eq!(record["count"], 1, "{record}");

    // Changed: read again (and failing again, counted).
    publish(&bad, b"still not a mesh, but longer\n");
    daemon.wait("the changed file's failure", |r| !failures_of(r, &bad).is_empty());
    let served = failures(&daemon.reports);
    let record = served.iter().find(|f| f["path"] == bad.to_str().unwrap()).unwrap();
    assert_eq!(record["count"], 2, "{record}");
    daemon.stop();
}

/// `/failures` as JSON records.
fn failures(reports: &Mutex<Vec<Report>>) -> Vec<serde_json::Value> {
    let (status, body) = common::get(common::api_address(reports), "/failures");
    assert!(status.contains("200"), "{status} {body}");
    serde_json::from_str(&body).unwrap()
}
