//! The daemon under hostile load, end to end through the binary (`cosma
//! serve` as a process, so its peak memory can be read from
//! `/proc/<pid>/status`).
//!
//! [`the_daemon_ingests_a_campaign_under_hostile_load`]: a generated
//! two-component campaign is written run by run into the watched root while,
//! at the same time,
//!
//! - stalled connections hold the API: half of them send half a request
//!   head and then nothing, half send a head one byte per second that never
//!   ends; one the daemon closes is opened again on the next second;
//! - slow readers ask for `/alerts/stream` or a large answer on a small
//!   receive buffer and never read (again opened anew once closed);
//! - concurrent clients ask for `/health`, `/components`, `/failures` and
//!   `/metrics` over and over, each `/health` timed;
//! - bad files arrive in the runs: a truncated OBJ, a truncated binary PLY,
//!   binary garbage named `.obj`, NaN coordinates, a link to `/etc/passwd`
//!   named as a step, a FIFO named as a step, a file twice the per-file
//!   limit (`[watch] max_file_mb`, when the binary has that key; else a
//!   printed note and the file is only a bad file), a run directory linked
//!   from outside the root, a run name used under a second root, and a
//!   3-triangle first step of a new component (whose later valid runs must
//!   still be stored).
//!
//! Afterwards every valid step is stored exactly once (the store is opened
//! after the daemon stopped) and nothing else is; each bad file is in
//! `/failures` (the link leaving the root instead in the log, never read),
//! with no more than a short escaped excerpt; `/etc/passwd`'s first line
//! appears in no answer and no log line; every request got an answer (`200`,
//! or `503` from the connection cap while flooded: both counted); the daemon
//! stops cleanly on SIGTERM; its peak memory (VmHWM) stays under a bound.
//! Every check that fails is listed, not only the first.
//!
//! Sizes come from the environment (the defaults fit the suite: a debug
//! build on a 2-core machine): `COSMA_SOAK_SCALE` (1) multiplies runs,
//! stalled connections and slow readers; `COSMA_SOAK_RUNS` (4 per scale),
//! `COSMA_SOAK_STEPS` (4), `COSMA_SOAK_VERTICES` (1500),
//! `COSMA_SOAK_STALLED` (1000 per scale), `COSMA_SOAK_SLOW` (16 per scale),
//! `COSMA_SOAK_CLIENTS` (200), `COSMA_SOAK_MAX_FILE_MB` (the per-file limit
//! set, 1; the oversized file is twice that) and `COSMA_SOAK_MAX_RSS_MB`
//! (the peak-memory bound asserted, see [`MAX_RSS_MB`]) set them one by one.
//! `deploy/soak.sh` runs it at a large scale on a release build. Run with
//! `--nocapture` for the summary line.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

use cosma::mesh::io::write_mesh;
use cosma::mesh::TriMesh;
use crash::{Campaign, CampaignSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Default peak-memory bound (MB of VmHWM) at scale 1: about 2.5 times
/// what a debug daemon peaked at there (the figure is in the commit log).
const MAX_RSS_MB: u64 = 150;
/// What each further step of `COSMA_SOAK_SCALE` (more runs, more held
/// connections) adds to the default bound.
const RSS_MB_PER_SCALE: u64 = 50;

/// The request heads of the stalled connections: one never finished, one
/// that grows by a byte a second and never ends.
const HALF_HEAD: &[u8] = b"GET /health HTTP/1.1\r\nHost: x\r\n";
const TRICKLE_HEAD: &[u8] = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: ";

/// What the API clients ask for, in turn.
const PATHS: [&str; 4] = ["/health", "/components", "/failures", "/metrics"];

/// `/etc/passwd`'s first line starts so; it must never be quoted.
const PASSWD: &str = "root:x:0:0";

struct Sizes {
    runs: usize,
    steps: usize,
    vertices: usize,
    stalled: usize,
    slow: usize,
    clients: usize,
    max_file_mb: u64,
    max_rss_mb: u64,
}

fn env_or(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Ok(v) => v.trim().parse().unwrap_or_else(|_| panic!("{name}={v:?}: not a whole number")),
        Err(_) => default,
    }
}

fn sizes() -> Sizes {
    let scale = env_or("COSMA_SOAK_SCALE", 1).max(1);
    let s = Sizes {
        runs: env_or("COSMA_SOAK_RUNS", 4 * scale) as usize,
        steps: env_or("COSMA_SOAK_STEPS", 4) as usize,
        vertices: env_or("COSMA_SOAK_VERTICES", 1500) as usize,
        stalled: env_or("COSMA_SOAK_STALLED", 1000 * scale) as usize,
        slow: env_or("COSMA_SOAK_SLOW", 16 * scale) as usize,
        clients: env_or("COSMA_SOAK_CLIENTS", 200) as usize,
        max_file_mb: env_or("COSMA_SOAK_MAX_FILE_MB", 1).max(1),
        max_rss_mb: env_or("COSMA_SOAK_MAX_RSS_MB", MAX_RSS_MB + RSS_MB_PER_SCALE * (scale - 1)),
    };
    assert!(s.runs >= 2, "COSMA_SOAK_RUNS: at least 2 (the second component's template comes from run 1)");
    assert!(s.steps >= 2, "COSMA_SOAK_STEPS: at least 2");
    s
}

/// Raises this process's open-file limit to its hard limit (the daemon
/// inherits it) and returns the soft limit now in force.
fn raise_fd_limit() -> u64 {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit/setrlimit on a valid struct of this process.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) == 0 && lim.rlim_cur < lim.rlim_max {
            let want = libc::rlimit { rlim_cur: lim.rlim_max, rlim_max: lim.rlim_max };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &want) == 0 {
                lim = want;
            }
        }
    }
    lim.rlim_cur
}

// ---------------------------------------------------------------------------
// The daemon.

/// `cosma serve` with its log lines collected; killed when dropped (a
/// failing check must not leave it running).
struct Daemon {
    child: Child,
    log: Arc<Mutex<Vec<String>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

impl Daemon {
    fn start(config: &Path) -> Daemon {
        let mut child = Command::new(env!("CARGO_BIN_EXE_cosma"))
            .args(["serve", "--config"])
            .arg(config)
            .env("RUST_LOG", "info")
            .env("NO_COLOR", "1")
            .env_remove("COSMA_TOKEN")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(Vec::new()));
        let mut readers = Vec::new();
        for stream in
            [Box::new(child.stderr.take().unwrap()) as Box<dyn Read + Send>, Box::new(child.stdout.take().unwrap())]
        {
            let log = log.clone();
            readers.push(std::thread::spawn(move || {
                for line in BufReader::new(stream).lines().map_while(Result::ok) {
                    log.lock().unwrap().push(line);
                }
            }));
        }
        Daemon { child, log, readers }
    }

    /// The API's address, once the daemon logged it.
    fn address(&self, deadline: Duration) -> SocketAddr {
        let t = Instant::now();
        loop {
            let found = self.log.lock().unwrap().iter().find_map(|l| {
                let rest = &l[l.find("HTTP API on http://")? + "HTTP API on http://".len()..];
                rest.split_whitespace().next()?.parse().ok()
            });
            if let Some(a) = found {
                return a;
            }
            if t.elapsed() > deadline {
                panic!("no API address in:\n{}", self.log.lock().unwrap().join("\n"));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// VmHWM of the process, in kB.
    fn peak_kb(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id())).unwrap();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            .expect("VmHWM in /proc/<pid>/status")
    }

    /// SIGTERM, then waits up to `grace`; whether it exited successfully in
    /// time (killed otherwise).
    fn stop(&mut self, grace: Duration) -> Result<(), String> {
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let t = Instant::now();
        let result = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break if status.success() { Ok(()) } else { Err(format!("exited with {status}")) };
            }
            if t.elapsed() > grace {
                let _ = self.child.kill();
                let _ = self.child.wait();
                break Err(format!("did not stop within {} s of SIGTERM (killed)", grace.as_secs()));
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        for r in self.readers.drain(..) {
            let _ = r.join();
        }
        result
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Whether this build of cosma knows `[watch] max_file_mb` (`cosma validate`
/// on a file that sets it).
fn knows_max_file_mb(dir: &Path) -> bool {
    let probe = dir.join("probe.toml");
    std::fs::write(&probe, "[watch]\nroots = [\"probe-runs\"]\nmax_file_mb = 1\n[store]\npath = \"probe-store\"\n")
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_cosma")).arg("validate").arg(&probe).current_dir(dir).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    if out.status.success() {
        return true;
    }
    assert!(err.contains("max_file_mb"), "cosma validate failed on the probe for another reason: {err}");
    false
}

// ---------------------------------------------------------------------------
// The load.

/// One HTTP answer as a client saw it.
struct Answer {
    path: &'static str,
    /// The status code, or the error that stood in for an answer.
    status: Result<u16, String>,
    latency: Duration,
}

/// A plain HTTP/1.1 GET (`Connection: close`), read to the end.
fn request(address: SocketAddr, path: &str, timeout: Duration) -> (Result<u16, String>, String) {
    // Which step failed is named: a reset at connect is the kernel's
    // queue, one on reading the daemon's close.
    let at = |step: &'static str| move |e: std::io::Error| std::io::Error::new(e.kind(), format!("{step}: {e}"));
    let attempt = || -> std::io::Result<(u16, String)> {
        let mut s = TcpStream::connect_timeout(&address, timeout).map_err(at("connect"))?;
        s.set_read_timeout(Some(timeout))?;
        s.set_write_timeout(Some(timeout))?;
        // A daemon past its connection cap may answer 503 and close before
        // the request is written: the answer is read all the same.
        let sent = write!(s, "GET {path} HTTP/1.1\r\nHost: cosma\r\nConnection: close\r\n\r\n");
        let mut bytes = Vec::new();
        let read = s.read_to_end(&mut bytes);
        if bytes.is_empty() {
            sent.map_err(at("write"))?;
            read.map_err(at("read"))?;
        }
        let text = String::from_utf8_lossy(&bytes).into_owned();
        let code = text
            .strip_prefix("HTTP/1.1 ")
            .and_then(|t| t.get(..3))
            .and_then(|c| c.parse().ok())
            .ok_or_else(|| std::io::Error::other(format!("no status line in {} bytes", bytes.len())))?;
        Ok((code, text))
    };
    match attempt() {
        Ok((code, text)) => (Ok(code), text),
        Err(e) => (Err(format!("{:?}: {e}", e.kind())), String::new()),
    }
}

/// `request` until it is answered 200 (the flood over, a 503 is retried).
fn get_ok(address: SocketAddr, path: &str) -> Result<String, String> {
    let t = Instant::now();
    loop {
        match request(address, path, Duration::from_secs(30)) {
            (Ok(200), text) => return Ok(text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default()),
            (status, _) if t.elapsed() > Duration::from_secs(30) => return Err(format!("GET {path}: {status:?}")),
            _ => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// Figures of the stalled connections and slow readers.
#[derive(Default)]
struct HeldFigures {
    opened: usize,
    closed_by_daemon: usize,
    connect_errors: usize,
    peak_open: usize,
}

#[derive(Clone, Copy)]
enum Held {
    HalfHead,
    Trickle,
    /// A request for this path sent whole, the answer never read.
    SlowReader(&'static str),
}

/// Whether the daemon closed (or reset) the connection: POLLRDHUP sees the
/// peer's FIN even with its answer still unread in the buffer.
fn closed_by_peer(s: &TcpStream) -> bool {
    let mut p = libc::pollfd { fd: s.as_raw_fd(), events: libc::POLLRDHUP, revents: 0 };
    // SAFETY: poll(2) on one valid pollfd, no wait.
    let n = unsafe { libc::poll(&mut p, 1, 0) };
    n > 0 && p.revents & (libc::POLLRDHUP | libc::POLLHUP | libc::POLLERR) != 0
}

fn open_held(address: SocketAddr, kind: Held) -> std::io::Result<TcpStream> {
    let mut s = TcpStream::connect_timeout(&address, Duration::from_secs(5))?;
    match kind {
        Held::HalfHead => s.write_all(HALF_HEAD)?,
        Held::Trickle => s.write_all(&TRICKLE_HEAD[..1])?,
        Held::SlowReader(path) => {
            let small: libc::c_int = 2048;
            // SAFETY: setsockopt(2) on our own socket with a c_int value.
            unsafe {
                libc::setsockopt(
                    s.as_raw_fd(),
                    libc::SOL_SOCKET,
                    libc::SO_RCVBUF,
                    &small as *const libc::c_int as *const libc::c_void,
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                );
            }
            write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n")?;
        }
    }
    s.set_nonblocking(true)?;
    Ok(s)
}

/// Keeps `kinds.len()` held connections open until `stop`, one tick a
/// second: a closed one is opened again, the trickling ones get their next
/// byte.
fn hold(address: SocketAddr, kinds: Vec<Held>, stop: Arc<AtomicBool>) -> HeldFigures {
    let mut f = HeldFigures::default();
    let mut slots: Vec<Option<(TcpStream, usize)>> = kinds.iter().map(|_| None).collect();
    while !stop.load(Ordering::Relaxed) {
        let tick = Instant::now();
        for (slot, &kind) in slots.iter_mut().zip(&kinds) {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            if let Some((s, sent)) = slot {
                if closed_by_peer(s) {
                    f.closed_by_daemon += 1;
                    *slot = None;
                } else if let Held::Trickle = kind {
                    let byte = if *sent < TRICKLE_HEAD.len() { TRICKLE_HEAD[*sent] } else { b'a' };
                    match s.write(&[byte]) {
                        Ok(_) => *sent += 1,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                        Err(_) => {
                            f.closed_by_daemon += 1;
                            *slot = None;
                        }
                    }
                }
            } else {
                match open_held(address, kind) {
                    Ok(s) => {
                        f.opened += 1;
                        *slot = Some((s, 1));
                    }
                    Err(_) => f.connect_errors += 1,
                }
            }
        }
        f.peak_open = f.peak_open.max(slots.iter().filter(|s| s.is_some()).count());
        std::thread::sleep(Duration::from_secs(1).saturating_sub(tick.elapsed()));
    }
    f
}

/// One API client: requests in turn with a pause of 100 to 400 ms, until
/// `stop` (and at least `min` requests). Answers that quote `/etc/passwd`
/// are counted in `leaks`.
fn client(address: SocketAddr, id: usize, min: usize, stop: Arc<AtomicBool>, leaks: Arc<AtomicUsize>) -> Vec<Answer> {
    let mut rng = StdRng::seed_from_u64(id as u64);
    let mut answers = Vec::new();
    for i in 0.. {
        if i >= min && stop.load(Ordering::Relaxed) {
            break;
        }
        let path = PATHS[(id + i) % PATHS.len()];
        let t = Instant::now();
        let (status, text) = request(address, path, Duration::from_secs(30));
        answers.push(Answer { path, status, latency: t.elapsed() });
        if text.contains(PASSWD) {
            leaks.fetch_add(1, Ordering::Relaxed);
        }
        std::thread::sleep(Duration::from_millis(rng.random_range(100..400)));
    }
    answers
}

// ---------------------------------------------------------------------------
// The campaign and the bad files.

/// Writes `bytes` under a temporary name in `dir` and renames it to `name`,
/// as a solver with rename-on-close does.
fn publish(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let tmp = dir.join(format!(".{name}"));
    std::fs::write(&tmp, bytes).unwrap();
    let path = dir.join(name);
    std::fs::rename(&tmp, &path).unwrap();
    path
}

/// A mesh as the bytes of a file of `name`'s format.
fn mesh_bytes(scratch: &Path, mesh: &TriMesh, name: &str) -> Vec<u8> {
    let path = scratch.join(name);
    write_mesh(&path, mesh, None).unwrap();
    std::fs::read(&path).unwrap()
}

/// A bad file and what it must come to.
struct Bad {
    what: &'static str,
    path: PathBuf,
    /// A word the failure must contain (None: any error).
    says: Option<&'static str>,
}

/// Writes one bad file of each kind into `rail` (a valid run's component
/// directory); returns them (the link to `/etc/passwd` separately: it must
/// not reach `/failures` at all).
fn write_bad_files(
    rail: &Path,
    scratch: &Path,
    valid: &TriMesh,
    oversize_mb: u64,
    limited: bool,
) -> (Vec<Bad>, PathBuf) {
    let mut bad = Vec::new();
    let obj = mesh_bytes(scratch, valid, "valid.obj");
    // Cut inside the vertex lines: no face survives, whatever the parser.
    let first_face = obj.windows(3).position(|w| w == b"\nf ").expect("an OBJ with faces");
    bad.push(Bad { what: "truncated OBJ", path: publish(rail, "step-900.obj", &obj[..first_face / 2]), says: None });
    let ply = mesh_bytes(scratch, valid, "valid.ply");
    let cut = &ply[..ply.len() * 3 / 5];
    bad.push(Bad { what: "truncated binary PLY", path: publish(rail, "step-901.ply", cut), says: None });
    let mut rng = StdRng::seed_from_u64(902);
    let garbage: Vec<u8> = (0..4096).map(|_| rng.random()).collect();
    bad.push(Bad { what: "binary garbage", path: publish(rail, "step-902.obj", &garbage), says: None });
    let text = String::from_utf8(obj.clone()).unwrap();
    let mut seen = 0;
    let nan: String = text
        .lines()
        .map(|l| {
            seen += l.starts_with("v ") as usize;
            if l.starts_with("v ") && seen == 10 {
                "v nan 0 inf".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    bad.push(Bad { what: "NaN coordinates", path: publish(rail, "step-903.obj", nan.as_bytes()), says: None });
    // A link out of the root, made under a temporary name and renamed.
    let link = rail.join("step-904.obj");
    std::os::unix::fs::symlink("/etc/passwd", rail.join(".step-904.obj")).unwrap();
    std::fs::rename(rail.join(".step-904.obj"), &link).unwrap();
    let fifo = rail.join("step-905.obj");
    let tmp = std::ffi::CString::new(rail.join(".step-905.obj").into_os_string().into_encoded_bytes()).unwrap();
    // SAFETY: mkfifo(3) with a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(tmp.as_ptr(), 0o644) }, 0, "mkfifo");
    std::fs::rename(rail.join(".step-905.obj"), &fifo).unwrap();
    bad.push(Bad { what: "FIFO", path: fifo, says: None });
    // Vertex lines without a face: a bad mesh even when read whole.
    let line = b"v 0.125 0.25 0.5\n";
    let big: Vec<u8> = line.iter().copied().cycle().take((oversize_mb << 20) as usize).collect();
    let says = if limited { Some("max_file_mb") } else { None };
    bad.push(Bad { what: "oversized", path: publish(rail, "step-906.obj", &big), says });
    (bad, link)
}

/// A 3-triangle mesh: far too small to be a component's template.
fn three_triangles() -> TriMesh {
    TriMesh {
        positions: vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.1, 0.0], [0.0, 0.1, 0.0], [0.05, 0.15, 0.0]],
        faces: vec![[0, 1, 2], [0, 2, 3], [3, 2, 4]],
    }
}

fn percentile(sorted: &[Duration], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 * p).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i].as_secs_f64() * 1e3
}

fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

#[test]
fn the_daemon_ingests_a_campaign_under_hostile_load() {
    let sz = sizes();
    let started = Instant::now();
    let mut notes: Vec<String> = Vec::new();
    let mut problems: Vec<String> = Vec::new();

    // File descriptors: the held connections and the clients, and room for
    // the test's own files.
    let fds = raise_fd_limit();
    let mut stalled = sz.stalled;
    let need = (stalled + sz.slow + sz.clients + 256) as u64;
    if need > fds {
        stalled = (fds as usize).saturating_sub(sz.slow + sz.clients + 256);
        notes.push(format!("open-file limit {fds}: {stalled} stalled connections instead of {}", sz.stalled));
    }

    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().canonicalize().unwrap();
    let (root_a, root_b, store) = (base.join("runs-a"), base.join("runs-b"), base.join("store"));
    let (scratch, outside) = (base.join("scratch"), base.join("outside"));
    for d in [&root_a, &root_b, &scratch, &outside] {
        std::fs::create_dir_all(d).unwrap();
    }
    let limited = knows_max_file_mb(&base);
    if !limited {
        notes.push("this cosma has no [watch] max_file_mb: the oversized file is only checked as a bad file".into());
    }
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let config = base.join("cosma.toml");
    std::fs::write(
        &config,
        format!(
            "[watch]\nroots = [{:?}, {:?}]\ndebounce_ms = 100\n{}[runs]\nfinished = \"marker\"\n\
             [model]\npath = {model:?}\nbatch = 8\n[remesh]\nbase_faces = 40\n[store]\npath = {:?}\n\
             [http]\naddress = \"127.0.0.1:0\"\n",
            root_a.display().to_string(),
            root_b.display().to_string(),
            if limited { format!("max_file_mb = {}\n", sz.max_file_mb) } else { String::new() },
            store.display().to_string(),
        ),
    )
    .unwrap();

    let spec = CampaignSpec { runs: sz.runs, steps: sz.steps, seed: 20, branches: 2, vertices: sz.vertices };
    let campaign = Campaign::new(&spec).unwrap();
    let run_name = |r: usize| format!("run-{r:03}");
    let (rail, cross) = ("rail", "crossmember");
    // Every valid step: the rail of every run, the crossmember of every run
    // but the first (whose only crossmember step is the 3-triangle one).
    let mut expected: BTreeMap<(&str, String), BTreeSet<u64>> = BTreeMap::new();
    for r in 0..sz.runs {
        expected.insert((rail, run_name(r)), (0..sz.steps as u64).collect());
        if r > 0 {
            expected.insert((cross, run_name(r)), (0..sz.steps as u64).collect());
        }
    }
    let total: usize = expected.values().map(BTreeSet::len).sum();

    let mut daemon = Daemon::start(&config);
    let address = daemon.address(Duration::from_secs(120));

    let stop = Arc::new(AtomicBool::new(false));
    let leaks = Arc::new(AtomicUsize::new(0));
    let mut kinds: Vec<Held> = (0..stalled).map(|i| if i % 2 == 0 { Held::HalfHead } else { Held::Trickle }).collect();
    let big = ["/alerts/stream", "/components/rail/scores.vtk", "/components/rail/embedding", "/metrics"];
    kinds.extend((0..sz.slow).map(|i| Held::SlowReader(big[i % big.len()])));
    // 64 held connections a thread, so that a tick stays near a second even
    // when connecting takes a while.
    let holders: Vec<_> = kinds
        .chunks(64)
        .map(|chunk| {
            let (chunk, stop) = (chunk.to_vec(), stop.clone());
            std::thread::spawn(move || hold(address, chunk, stop))
        })
        .collect();
    let clients: Vec<_> = (0..sz.clients)
        .map(|id| {
            let (stop, leaks) = (stop.clone(), leaks.clone());
            std::thread::Builder::new()
                .stack_size(256 << 10)
                .spawn(move || client(address, id, 3, stop, leaks))
                .unwrap()
        })
        .collect();

    // The campaign, run by run, with the bad files in the middle of it.
    let mut bad = Vec::new();
    let mut passwd_link = PathBuf::new();
    let degenerate = publish(
        &root_a.join(run_name(0)).join(cross),
        "step-000.obj",
        &mesh_bytes(&scratch, &three_triangles(), "tri.obj"),
    );
    bad.push(Bad { what: "3-triangle first step of a new component", path: degenerate, says: None });
    let mut collision = (PathBuf::new(), PathBuf::new());
    for r in 0..sz.runs {
        let run = root_a.join(run_name(r));
        for s in 0..sz.steps {
            let name = format!("{}.obj", Campaign::step_name(s));
            let rail_mesh = mesh_bytes(&scratch, &campaign.mesh(r, 0, s), "rail.obj");
            publish(&run.join(rail), &name, &rail_mesh);
            if r > 0 {
                publish(&run.join(cross), &name, &mesh_bytes(&scratch, &campaign.mesh(r, 1, s), "cross.obj"));
            }
            if r == 1 && s == 0 {
                let (files, link) =
                    write_bad_files(&run.join(rail), &scratch, &campaign.mesh(r, 0, 1), 2 * sz.max_file_mb, limited);
                bad.extend(files);
                passwd_link = link;
                // A run directory linked from outside the root: never ingested.
                publish(&outside.join("run-linked").join(rail), &name, &rail_mesh);
                std::os::unix::fs::symlink(outside.join("run-linked"), root_a.join("run-linked")).unwrap();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        std::fs::write(run.join("DONE"), b"").unwrap();
        if r == 1 {
            // The same run name under the second root, same files: one of
            // the two is refused, the other stored once.
            let twin = root_b.join(run_name(r));
            for s in 0..sz.steps {
                let name = format!("{}.obj", Campaign::step_name(s));
                publish(&twin.join(rail), &name, &mesh_bytes(&scratch, &campaign.mesh(r, 0, s), "rail.obj"));
            }
            std::fs::write(twin.join("DONE"), b"").unwrap();
            collision = (run, twin);
        }
    }
    let written = started.elapsed();

    // Until every valid step is stored, or nothing more arrives for a while.
    let (mut stored, mut last_change, mut last_count) = (0usize, Instant::now(), 0usize);
    let ingest_deadline = Duration::from_secs(120 + 30 * sz.runs as u64);
    while stored < total && last_change.elapsed() < Duration::from_secs(30) && started.elapsed() < ingest_deadline {
        if let (Ok(200), text) = request(address, "/health", Duration::from_secs(30)) {
            let body = text.split_once("\r\n\r\n").map(|(_, b)| b).unwrap_or_default();
            let health: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
            stored = health["steps"].as_u64().unwrap_or(0) as usize;
            if stored != last_count {
                (last_count, last_change) = (stored, Instant::now());
            }
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    let ingested = started.elapsed();
    if stored != total {
        problems.push(format!("/health counts {stored} stored steps, {total} valid ones were written"));
    }

    // The load ends; every answer is collected.
    stop.store(true, Ordering::Relaxed);
    let held: Vec<HeldFigures> = holders.into_iter().map(|h| h.join().unwrap()).collect();
    let answers: Vec<Answer> = clients.into_iter().flat_map(|c| c.join().unwrap()).collect();

    // What the API says once the flood is over.
    let mut bodies = Vec::new();
    let failures: Vec<(PathBuf, String)> = match get_ok(address, "/failures") {
        Ok(body) => {
            let all: Vec<serde_json::Value> = serde_json::from_str(&body).unwrap();
            bodies.push(body);
            all.iter()
                .map(|f| (PathBuf::from(f["path"].as_str().unwrap()), f["error"].as_str().unwrap().to_string()))
                .collect()
        }
        Err(e) => {
            problems.push(format!("after the load: {e}"));
            Vec::new()
        }
    };
    let metrics = get_ok(address, "/metrics").unwrap_or_else(|e| {
        problems.push(format!("after the load: {e}"));
        String::new()
    });
    for path in ["/components", "/components/rail", "/components/crossmember", "/alerts"] {
        match get_ok(address, path) {
            Ok(body) => bodies.push(body),
            Err(e) => problems.push(format!("after the load: {e}")),
        }
    }
    let peak_mb = daemon.peak_kb() as f64 / 1024.0;
    if let Err(e) = daemon.stop(Duration::from_secs(60)) {
        problems.push(format!("SIGTERM: {e}"));
    }
    let log = daemon.log.lock().unwrap().clone();

    // Every valid step stored once, nothing else.
    match cosma::store::Store::open(&store) {
        Ok(s) => {
            for ((component, run), want) in &expected {
                let got: BTreeSet<u64> = s.steps(component, run).unwrap().into_iter().map(|(k, _)| k).collect();
                if &got != want {
                    problems.push(format!("{component}/{run}: stored steps {got:?}, want {want:?}"));
                }
            }
            if s.num_steps() != total {
                problems.push(format!("the store holds {} steps, {total} valid ones were written", s.num_steps()));
            }
            for component in [rail, cross] {
                for r in s.runs(component).unwrap() {
                    let steps = s.steps(component, &r.name).unwrap().len();
                    if steps > 0 && !expected.contains_key(&(component, r.name.clone())) {
                        problems.push(format!("{component}/{}: {steps} steps stored, none should be", r.name));
                    }
                }
            }
        }
        Err(e) => problems.push(format!("opening the store after the stop: {e}")),
    }
    if metric(&metrics, "cosma_timesteps_duplicate_total") != Some(0.0) {
        problems.push(format!("duplicates: {:?}", metric(&metrics, "cosma_timesteps_duplicate_total")));
    }
    if metric(&metrics, "cosma_timesteps_ingested_total") != Some(total as f64) {
        problems.push(format!(
            "cosma_timesteps_ingested_total {:?}, {total} valid steps",
            metric(&metrics, "cosma_timesteps_ingested_total")
        ));
    }

    // Each bad file in /failures, briefly and escaped; the collision once.
    let failed = |p: &Path| failures.iter().find(|(f, _)| f == p).map(|(_, e)| e.clone());
    for b in &bad {
        match failed(&b.path) {
            None => problems.push(format!("{} ({}) is not in /failures", b.what, b.path.display())),
            Some(e) => {
                if let Some(word) = b.says {
                    if !e.contains(word) {
                        problems.push(format!("{}: the failure does not name {word}: {e}", b.what));
                    }
                }
            }
        }
    }
    match (failed(&collision.0), failed(&collision.1)) {
        (Some(e), None) | (None, Some(e)) if e.contains("unique") => {}
        other => problems.push(format!("run name under two roots: want one refusal naming it unique, got {other:?}")),
    }
    let known: BTreeSet<&Path> =
        bad.iter().map(|b| b.path.as_path()).chain([collision.0.as_path(), collision.1.as_path()]).collect();
    for (path, error) in &failures {
        if !known.contains(path.as_path()) {
            problems.push(format!("unexpected failure {}: {error}", path.display()));
        }
        if error.chars().count() > cosma::source::FAILURE_CHARS || error.chars().any(char::is_control) {
            problems.push(format!("failure of {} is long or unescaped: {error:?}", path.display()));
        }
    }
    if failed(&passwd_link).is_some() || failures.iter().any(|(p, _)| p.starts_with(root_a.join("run-linked"))) {
        problems.push("a link leaving the root reached /failures (it was followed)".into());
    }
    if !log.iter().any(|l| l.contains("step-904.obj") && l.contains("not followed")) {
        problems.push("no log line says the link to /etc/passwd is not followed".into());
    }
    let leaked = leaks.load(Ordering::Relaxed)
        + bodies.iter().filter(|b| b.contains(PASSWD)).count()
        + log.iter().filter(|l| l.contains(PASSWD)).count();
    if leaked > 0 {
        problems.push(format!("{PASSWD} quoted {leaked} times in answers or the log"));
    }
    let panics = log.iter().filter(|l| l.contains("panicked")).count();
    if panics > 0 {
        problems.push(format!("{panics} panics in the log"));
    }

    // The API answered throughout.
    let mut by_path: BTreeMap<&str, BTreeMap<String, usize>> = BTreeMap::new();
    for a in &answers {
        let key = match &a.status {
            Ok(code) => code.to_string(),
            Err(e) => e.clone(),
        };
        *by_path.entry(a.path).or_default().entry(key).or_default() += 1;
    }
    for (path, outcomes) in &by_path {
        for (outcome, n) in outcomes {
            if outcome != "200" && outcome != "503" {
                problems.push(format!("{path}: {n} x {outcome}"));
            }
        }
    }
    let mut health: Vec<Duration> = answers.iter().filter(|a| a.path == "/health").map(|a| a.latency).collect();
    health.sort();
    let count = |path: &str, code: &str| by_path.get(path).and_then(|m| m.get(code)).copied().unwrap_or(0);
    if count("/health", "200") == 0 {
        problems.push("no /health answered 200 while the load ran".into());
    }
    if peak_mb > sz.max_rss_mb as f64 {
        problems.push(format!("peak memory {peak_mb:.0} MB over the bound of {} MB", sz.max_rss_mb));
    }

    let sum = |f: fn(&HeldFigures) -> usize| held.iter().map(f).sum::<usize>();
    let summary = format!(
        "soak: {} runs x {} steps ({total} valid steps, {} bad files) written in {:.1} s, {stored} stored after {:.1} s; \
         /health: {} answered ({} x 200, {} x 503), p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; \
         all requests: {} ({} x 503); held connections: {stalled} stalled + {} slow readers, {} opened, \
         {} closed by the daemon, peak {} open, {} connect errors; daemon peak memory (VmHWM) {peak_mb:.0} MB \
         (bound {} MB); {} problems; {:.1} s in all",
        sz.runs,
        sz.steps,
        bad.len() + 3,
        written.as_secs_f64(),
        ingested.as_secs_f64(),
        health.len(),
        count("/health", "200"),
        count("/health", "503"),
        percentile(&health, 0.50),
        percentile(&health, 0.99),
        percentile(&health, 1.0),
        answers.len(),
        answers.iter().filter(|a| a.status == Ok(503)).count(),
        sz.slow,
        sum(|f| f.opened),
        sum(|f| f.closed_by_daemon),
        sum(|f| f.peak_open),
        sum(|f| f.connect_errors),
        sz.max_rss_mb,
        problems.len(),
        started.elapsed().as_secs_f64(),
    );
    for n in &notes {
        eprintln!("soak: note: {n}");
    }
    eprintln!("{summary}");
    assert!(problems.is_empty(), "{} problems:\n  {}\nlog tail:\n{}", problems.len(), problems.join("\n  "), {
        let tail = log.len().saturating_sub(40);
        log[tail..].join("\n")
    });
}
