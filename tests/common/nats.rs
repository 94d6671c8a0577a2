//! A `nats-server` of the test's own: started with JetStream on a free
//! loopback port and a temporary store directory, killed and started again
//! on the same port and directory (the server-restart fault), killed on
//! drop.
//!
//! The binary is `$COSMA_NATS_SERVER`, else `nats-server` on `PATH`, else
//! the one `deploy/nats/install.sh` installs by default; it must be 2.10 or
//! later (Debian's 2.9 cannot create KV buckets through async-nats). Without
//! one a test prints that it is skipped and why; `COSMA_REQUIRE_NATS=1`
//! (set by `.ci/run`) makes that a failure, so a skip cannot hide in CI.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How long a starting server may take to answer its health check.
const READY_WITHIN: Duration = Duration::from_secs(15);

/// A running `nats-server` with JetStream.
pub struct NatsServer {
    bin: PathBuf,
    port: u16,
    monitor: u16,
    dir: tempfile::TempDir,
    child: Option<Child>,
}

/// `(major, minor)` of `nats-server --version` ("nats-server: v2.15.1").
fn version(bin: &Path) -> Result<(u32, u32), String> {
    let out =
        Command::new(bin).arg("--version").output().map_err(|e| format!("{} does not run: {e}", bin.display()))?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let v = text
        .split_whitespace()
        .find_map(|w| w.strip_prefix('v'))
        .ok_or_else(|| format!("{} --version printed {text:?}", bin.display()))?;
    let mut parts = v.split('.').map(|p| p.parse::<u32>());
    match (parts.next(), parts.next()) {
        (Some(Ok(major)), Some(Ok(minor))) => Ok((major, minor)),
        _ => Err(format!("{} --version printed {text:?}", bin.display())),
    }
}

fn usable(bin: &Path) -> Result<(), String> {
    match version(bin)? {
        (major, minor) if (major, minor) >= (2, 10) => Ok(()),
        (major, minor) => Err(format!(
            "{} is nats-server {major}.{minor}; 2.10 or later is needed (2.9 cannot create KV buckets); run \
             deploy/nats/install.sh and set COSMA_NATS_SERVER",
            bin.display()
        )),
    }
}

/// The server binary to use, or why there is none.
fn find() -> Result<PathBuf, String> {
    if let Some(bin) = std::env::var_os("COSMA_NATS_SERVER") {
        let bin = PathBuf::from(bin);
        // Named explicitly: a wrong path is a mistake, not a reason to skip.
        if let Err(why) = usable(&bin) {
            panic!("COSMA_NATS_SERVER: {why}");
        }
        return Ok(bin);
    }
    let mut why = Vec::new();
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("nats-server"))
        .find(|p| p.is_file());
    let installed = std::env::var_os("HOME")
        .map(|h| PathBuf::from(h).join(".cache/cosma/nats-server-2.15.1/bin/nats-server"))
        .filter(|p| p.is_file());
    for bin in on_path.into_iter().chain(installed) {
        match usable(&bin) {
            Ok(()) => return Ok(bin),
            Err(e) => why.push(e),
        }
    }
    if why.is_empty() {
        why.push(
            "no nats-server on PATH and none installed by deploy/nats/install.sh (run it, or set \
             COSMA_NATS_SERVER)"
                .into(),
        );
    }
    Err(why.join("; "))
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

impl NatsServer {
    /// Starts a server for `test`, or says why the test is skipped and
    /// gives `None` (a failure under `COSMA_REQUIRE_NATS=1`).
    pub fn start(test: &str) -> Option<Self> {
        let bin = match find() {
            Ok(bin) => bin,
            Err(why) => {
                if std::env::var_os("COSMA_REQUIRE_NATS").is_some_and(|v| v != "0") {
                    panic!("{test}: COSMA_REQUIRE_NATS is set but {why}");
                }
                // Straight to stderr: the harness captures the macros'
                // output of passing tests, and a skip must be seen.
                let _ = writeln!(std::io::stderr(), "{test}: SKIPPED: {why}");
                return None;
            }
        };
        let mut server =
            NatsServer { bin, port: free_port(), monitor: free_port(), dir: tempfile::tempdir().unwrap(), child: None };
        server.spawn();
        Some(server)
    }

    /// The URL clients connect to.
    pub fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    /// The `[cluster]` section for this server, with `extra` keys.
    pub fn cluster(&self, extra: &str) -> cosma::config::Cluster {
        let text = format!("[cluster]\nservers = [\"{}\"]\n{extra}\n", self.url());
        cosma::config::Config::from_toml_str(&text, "test config").unwrap().cluster.unwrap()
    }

    /// Kills the server (SIGKILL, as a crash) and starts it again on the
    /// same port and store directory.
    pub fn restart(&mut self) {
        self.stop();
        self.spawn();
    }

    /// Kills the server and waits for it to be gone.
    pub fn stop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    fn log(&self) -> PathBuf {
        self.dir.path().join("server.log")
    }

    fn spawn(&mut self) {
        let log = std::fs::OpenOptions::new().create(true).append(true).open(self.log()).unwrap();
        let child = Command::new(&self.bin)
            .args(["-js", "-a", "127.0.0.1", "-p", &self.port.to_string(), "-m", &self.monitor.to_string()])
            .arg("-sd")
            .arg(self.dir.path().join("store"))
            .stdin(Stdio::null())
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap_or_else(|e| panic!("{} does not start: {e}", self.bin.display()));
        self.child = Some(child);
        self.wait_ready();
    }

    /// Waits until the monitoring endpoint reports the server healthy with
    /// JetStream up (accepting connections alone comes earlier).
    fn wait_ready(&mut self) {
        let start = Instant::now();
        let addr = SocketAddr::from(([127, 0, 0, 1], self.monitor));
        loop {
            if let Some(status) = self.child.as_mut().and_then(|c| c.try_wait().unwrap()) {
                panic!("nats-server exited with {status}:\n{}", self.log_text());
            }
            if healthz(addr) {
                return;
            }
            assert!(
                start.elapsed() < READY_WITHIN,
                "nats-server not ready after {READY_WITHIN:?}:\n{}",
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(self.log()).unwrap_or_default()
    }
}

/// `GET /healthz` answered 200.
fn healthz(addr: SocketAddr) -> bool {
    let Ok(mut s) = TcpStream::connect_timeout(&addr, Duration::from_millis(200)) else {
        return false;
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(1)));
    if s.write_all(b"GET /healthz HTTP/1.0\r\nHost: nats\r\n\r\n").is_err() {
        return false;
    }
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    text.starts_with("HTTP/1.1 200") || text.starts_with("HTTP/1.0 200")
}

impl Drop for NatsServer {
    fn drop(&mut self) {
        self.stop();
    }
}
