//! The daemon recovers from a directory it could not read: a run
//! directory that arrives while the process is out of file descriptors
//! (the state a flood of connections leaves it in) is ingested once
//! descriptors are free again, with no event and no rescan to help.
//!
//! A test binary of its own: it takes every file descriptor of the
//! process for a moment, which other tests running beside it would not
//! survive. Running out of descriptors, unlike a `chmod 000`, stops root
//! too.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use cosma::api::metrics::Counters;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::mesh::io::write_mesh;
use crash::{Campaign, CampaignSpec};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Every free file descriptor of the process, taken until dropped: the
/// soft limit is lowered to the highest descriptor open, and the holes
/// below it are filled.
#[cfg(target_os = "linux")]
struct Exhausted {
    files: Vec<std::fs::File>,
    limit: libc::rlimit,
}

#[cfg(target_os = "linux")]
impl Exhausted {
    fn now() -> Exhausted {
        let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        // SAFETY: a valid pointer to an rlimit.
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit) }, 0);
        let highest = std::fs::read_dir("/proc/self/fd")
            .unwrap()
            .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<libc::rlim_t>().ok())
            .max()
            .unwrap();
        let low = libc::rlimit { rlim_cur: highest + 1, rlim_max: limit.rlim_max };
        // SAFETY: a valid pointer to an rlimit.
        assert_eq!(unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &low) }, 0);
        let mut files = Vec::new();
        loop {
            match std::fs::File::open("/dev/null") {
                Ok(f) => files.push(f),
                Err(e) => {
                    assert_eq!(e.raw_os_error(), Some(libc::EMFILE), "{e}");
                    break;
                }
            }
        }
        Exhausted { files, limit }
    }
}

#[cfg(target_os = "linux")]
impl Drop for Exhausted {
    fn drop(&mut self) {
        self.files.clear();
        // SAFETY: a valid pointer to an rlimit.
        unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &self.limit) };
    }
}

#[cfg(target_os = "linux")]
#[test]
fn a_directory_unreadable_for_a_moment_is_ingested_once_readable() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store, staging) = (dir.path().join("runs"), dir.path().join("store"), dir.path().join("staging"));
    std::fs::create_dir_all(&root).unwrap();
    let root = root.canonicalize().unwrap();
    // The run is written beside the root and moved in whole: its files
    // raise no event under the root.
    let campaign = Campaign::new(&CampaignSpec { runs: 1, steps: 2, seed: 4, branches: 1, vertices: 1500 }).unwrap();
    std::fs::create_dir_all(staging.join("r1/rail")).unwrap();
    write_mesh(staging.join("r1/rail/step-000.obj"), &campaign.mesh(0, 0, 0), None).unwrap();
    std::fs::write(staging.join("r1/DONE"), b"").unwrap();

    let cfg = common::daemon_config(&root, &store, "", "", "");
    assert_eq!(cfg.watch.rescan, None, "no periodic rescan to find it");
    let reports: Arc<Mutex<Vec<Report>>> = Arc::new(Mutex::new(Vec::new()));
    let (stop, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let r2 = reports.clone();
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap();
    });
    let deadline = Duration::from_secs(120);
    common::wait_for(&reports, "the API", deadline, |r| r.iter().any(|r| matches!(r, Report::Listening { .. })));

    let run = root.join("r1");
    let exhausted = Exhausted::now();
    std::fs::rename(staging.join("r1"), &run).unwrap();
    let unreadable = |r: &[Report]| {
        r.iter().any(|r| {
            matches!(r, Report::Problem { path, message } if *path == run && message.contains("cannot read the directory"))
        })
    };
    common::wait_for(&reports, "the watcher failing to read the run", Duration::from_secs(30), unreadable);
    // A look again fails too while the descriptors are out.
    std::thread::sleep(Duration::from_millis(1500));
    drop(exhausted);

    let ingested = |r: &[Report]| r.iter().any(|r| matches!(r, Report::Ingested { run, step: 0, .. } if run == "r1"));
    common::wait_for(&reports, "the run's step, once the directory is readable", deadline, ingested);
    drop(stop);
    service.join().unwrap();
}
