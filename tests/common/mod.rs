//! Shared helpers of the integration tests: where the GALLOP data is, the
//! skip-or-fail rule for tests that need it, and the daemon's test
//! configuration.

// Each test crate compiles this module and uses only part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// A data directory of `../shared/data` (`$env` overrides it), or `None`
/// when `marker` is not in it. A fresh clone has no `../shared`, so tests
/// print that they are skipped and why; CI sets `COSMA_REQUIRE_SHARED=1`,
/// which turns a missing directory into a failure so a skip can never hide
/// there.
pub fn shared_dir(test: &str, name: &str, env: &str, marker: &str) -> Option<PathBuf> {
    let dir = std::env::var_os(env)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(name));
    if dir.join(marker).exists() {
        return Some(dir);
    }
    if std::env::var_os("COSMA_REQUIRE_SHARED").is_some_and(|v| v != "0") {
        panic!("{test}: COSMA_REQUIRE_SHARED is set but the {name} data is not at {}", dir.display());
    }
    // Straight to stderr, not eprintln!: the test harness captures the
    // macros' output of passing tests, and a skip must be seen.
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{test}: SKIPPED: the {name} data is not at {} (set {env})", dir.display());
    None
}

/// The GALLOP data directory (`$COSMA_GALLOP_DIR`, else `../shared/data/gallop`
/// beside the checkout); see [`shared_dir`].
pub fn gallop_dir(test: &str) -> Option<PathBuf> {
    shared_dir(test, "gallop", "COSMA_GALLOP_DIR", "base")
}

/// The three animals with their published patch counts.
#[allow(dead_code)]
pub const ANIMALS: [(&str, usize); 3] = [("horse", 115), ("camel", 100), ("elephant", 120)];

/// The in-process daemon's configuration of the end-to-end tests: a
/// watched `root` with rename-on-close steps and `DONE` markers, the
/// shipped GALLOP model, 40 base faces, the store at `store` and the API on
/// a free port. `remesh` and `analysis` are more keys of those tables;
/// `extra`, more top-level tables (such as `[[webhooks]]`).
pub fn daemon_config(root: &Path, store: &Path, remesh: &str, analysis: &str, extra: &str) -> cosma::config::Config {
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
{remesh}
[analysis]
{analysis}
[store]
path = "{}"
[http]
address = "127.0.0.1:0"
{extra}
"#,
        root.display(),
        store.display()
    );
    cosma::config::Config::from_toml_str(&text, "test config").unwrap()
}

/// A plain HTTP/1.1 GET to the daemon's API: (status line, body).
pub fn get(address: std::net::SocketAddr, path: &str) -> (String, String) {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(address).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: cosma\r\nConnection: close\r\n\r\n").unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let status = text.lines().next().unwrap_or_default().to_string();
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
    (status, body)
}

/// Waits until `done` holds for the daemon's reports so far, failing the
/// test with them after `deadline`.
pub fn wait_for(
    reports: &std::sync::Mutex<Vec<cosma::daemon::pipeline::Report>>,
    what: &str,
    deadline: std::time::Duration,
    done: impl Fn(&[cosma::daemon::pipeline::Report]) -> bool,
) {
    let t = std::time::Instant::now();
    while !done(&reports.lock().unwrap()) {
        assert!(t.elapsed() < deadline, "timed out waiting for {what}: {:#?}", reports.lock().unwrap());
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// The address the daemon's API reported it listens on.
pub fn api_address(reports: &std::sync::Mutex<Vec<cosma::daemon::pipeline::Report>>) -> std::net::SocketAddr {
    reports
        .lock()
        .unwrap()
        .iter()
        .find_map(
            |r| if let cosma::daemon::pipeline::Report::Listening { address } = r { Some(*address) } else { None },
        )
        .expect("the API reported its address")
}

/// Writes `steps` of a run as `<root>/<run>/rail/step-NNN.obj` with rename
/// on close, then the run marker when `done`.
pub fn write_steps(
    root: &Path,
    run: &str,
    steps: std::ops::Range<usize>,
    done: bool,
    mesh: impl Fn(usize) -> cosma::mesh::TriMesh,
) {
    let dir = root.join(run).join("rail");
    std::fs::create_dir_all(&dir).unwrap();
    for step in steps {
        let tmp = dir.join(format!(".step-{step:03}.obj"));
        cosma::mesh::io::write_mesh(&tmp, &mesh(step), None).unwrap();
        std::fs::rename(&tmp, dir.join(format!("step-{step:03}.obj"))).unwrap();
    }
    if done {
        std::fs::write(root.join(run).join("DONE"), b"").unwrap();
    }
}

/// The failures reported for files of `run`, with their messages.
pub fn run_failures<'a>(r: &'a [cosma::daemon::pipeline::Report], run: &str) -> Vec<&'a str> {
    let dir = format!("/{run}/");
    r.iter()
        .filter_map(|x| match x {
            cosma::daemon::pipeline::Report::Failed { path, error } if path.to_string_lossy().contains(&dir) => {
                Some(error.as_str())
            }
            _ => None,
        })
        .collect()
}
