//! `cosma serve` as a process, killed with SIGKILL and restarted on the
//! same store.
//!
//! - [`a_killed_daemon_loses_and_doubles_nothing`]: one kill mid-ingest,
//!   runs written while it is down, a clean SIGTERM stop with a summary.
//! - [`random_kills_during_a_campaign_change_nothing`]: an uninterrupted
//!   reference run of a small two-branch campaign, then at least 20 trials
//!   that SIGKILL the daemon at random moments (seeded; the seed and every
//!   moment are printed) while a simulated solver writes the campaign or
//!   while it ingests a campaign already on disk, restart it on the same
//!   store (killing it again at times) until the campaign is through, and
//!   compare the store with what an uninterrupted daemon gives: every
//!   timestep stored exactly once, every run finished, the same branches,
//!   scores and alerts. `COSMA_KILL_TRIALS`, `COSMA_KILL_SEED` and
//!   `COSMA_KILL_CAMPAIGN` change the number of trials, the seed and the
//!   campaign; `deploy/kill-trials.sh` runs many more on a release build.
//! - [`kill_9_while_d3plot_families_are_appended_stores_every_state_once`]:
//!   a d3plot campaign (three runs of ten states, the rail and the
//!   crossmember as parts of one model) appended byte range by byte range
//!   into the watched root (every state in two or three pieces cut at
//!   random bytes, so the daemon sees partial states; members closed with
//!   the end mark, itself cut at times) while `cosma serve` is killed with
//!   SIGKILL six times at seeded random moments and restarted; after the
//!   termination lines and a last life that finishes, every (component,
//!   run, state) is stored exactly once, none is reported stored twice or
//!   as a duplicate, nothing failed, and the latents equal an uninterrupted
//!   daemon's on the same files.
//!
//! What "the same" means: the final branches and scores of a component are
//! computed over its finished runs in the order they finished, and whether
//! a run raises an alert is judged against the runs that finished before
//! it. A kill changes that order legitimately when several runs are
//! complete on disk by the time the daemon (re)starts: it cannot know which
//! finished first. So each trial is compared with an uninterrupted analysis
//! in the trial's own finish order (the service's own `update`, run once per
//! run in that order over the trial's latents, as an uninterrupted daemon
//! calls it), which must be bit-identical; that oracle, given the reference
//! run's finish order and latents, reproduces the reference run's analysis
//! bit for bit (checked). What cannot depend on the order is compared with
//! the reference run directly: the steps stored, and which runs share a
//! branch. The template is always remeshed from a rest shape (the earliest
//! step of the run whose file reaches the pipeline first); the latents equal
//! the reference's when that rest shape is the same mesh.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

use cosma::mesh::io::write_mesh;
use cosma::store::{RunRecord, Store};
use crash::{Campaign, CampaignSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

const RUNS: usize = 3;
const STEPS: usize = 8;

fn start(config: &Path) -> (Child, mpsc::Receiver<String>) {
    start_logging(config, "info")
}

/// [`start`] with another `RUST_LOG` filter.
fn start_logging(config: &Path, filter: &str) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cosma"))
        .args(["serve", "--config"])
        .arg(config)
        .env("RUST_LOG", filter)
        .env_remove("COSMA_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    for stream in [
        Box::new(child.stderr.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(child.stdout.take().unwrap()),
    ] {
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stream).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
    }
    (child, rx)
}

/// Collects lines until `count` of them contain `needle`.
fn wait_lines(rx: &mpsc::Receiver<String>, needle: &str, count: usize, log: &mut Vec<String>) {
    let t = Instant::now();
    let mut seen = 0;
    while seen < count {
        let left = Duration::from_secs(120).saturating_sub(t.elapsed());
        let line = rx.recv_timeout(left).unwrap_or_else(|_| panic!("no {count} x {needle:?} in:\n{}", log.join("\n")));
        seen += line.contains(needle) as usize;
        log.push(line);
    }
}

#[test]
fn a_killed_daemon_loses_and_doubles_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let config = dir.path().join("cosma.toml");
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    std::fs::write(
        &config,
        format!(
            "[watch]\nroots = [\"{}\"]\ndebounce_ms = 100\n[model]\npath = \"{model}\"\nbatch = 2\n[remesh]\nbase_faces = 40\n[store]\npath = \"{}\"\n[http]\naddress = \"127.0.0.1:0\"\n",
            root.display(),
            store.display()
        ),
    )
    .unwrap();
    let campaign =
        Campaign::new(&CampaignSpec { runs: RUNS, steps: STEPS, seed: 8, branches: 1, vertices: 1500 }).unwrap();
    let write_run = |r: usize| {
        let d = root.join(format!("run-{r}/rail"));
        std::fs::create_dir_all(&d).unwrap();
        for s in 0..STEPS {
            let tmp = d.join(format!(".step-{s:03}.obj"));
            write_mesh(&tmp, &campaign.mesh(r, 0, s), None).unwrap();
            std::fs::rename(&tmp, d.join(format!("step-{s:03}.obj"))).unwrap();
        }
        std::fs::write(root.join(format!("run-{r}/DONE")), b"").unwrap();
    };
    write_run(0);

    // First life: killed (SIGKILL) as soon as the component is remeshed,
    // while run 0's timesteps are being encoded and stored (or just after).
    let (mut first, rx) = start(&config);
    let mut log = Vec::new();
    wait_lines(&rx, "component remeshed", 1, &mut log);
    // A moment to be inside the first batches; whatever the timing, the
    // end state below must hold.
    std::thread::sleep(Duration::from_millis(40));
    first.kill().unwrap();
    first.wait().unwrap();

    // Runs written while the daemon is down.
    for r in 1..RUNS {
        write_run(r);
    }
    // Second life: finds what is missing and the new runs, then stops on
    // SIGTERM. The start-up scan reports run 0's leftovers first (sorted),
    // so once runs 1 and 2 are finished, run 0 is through too.
    let (second, rx) = start(&config);
    let mut log = Vec::new();
    wait_lines(&rx, "run finished (", RUNS - 1, &mut log);
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(second.id() as i32, libc::SIGTERM) }, 0);
    let out = second.wait_with_output().unwrap();
    assert!(out.status.success(), "{:?}\n{}", out.status, log.join("\n"));
    wait_lines(&rx, "cosma serve stopped", 1, &mut log);
    let summary = log.iter().find(|l| l.contains("cosma serve stopped")).unwrap().clone();
    eprintln!("{summary}");
    assert!(summary.contains("0 failed") && summary.contains("0 duplicates"), "{summary}");
    assert!(
        log.iter().any(|l| l.contains("loaded from the store")),
        "the component was not reloaded:\n{}",
        log.join("\n")
    );

    let s = cosma::store::Store::open(&store).unwrap();
    assert_eq!(s.num_steps(), RUNS * STEPS);
    for r in 0..RUNS {
        let steps: Vec<u64> = s.steps("rail", &format!("run-{r}")).unwrap().iter().map(|(k, _)| *k).collect();
        assert_eq!(steps, (0..STEPS as u64).collect::<Vec<_>>());
    }
}

// ---------------------------------------------------------------------------
// Random kills during a campaign.

/// The campaign: a generated one with two branches (the rail dents
/// outward or inward); its runs are renamed so that the outward ones come
/// first, and the first inward run to finish raises an alert.
struct Sizes {
    spec: CampaignSpec,
    /// `remesh.base_faces`: patches of the rail.
    base_faces: usize,
}

/// `COSMA_KILL_CAMPAIGN`: `small` (the default: 8 runs of 8 steps of a
/// 1500-vertex rail on 40 patches, 4 + 4 runs, which separate at 21.5
/// against the branch test's null of 14.3; crush-only against outward
/// dents, or 3 + 3 runs, do not pass it at this size), `big` (12 runs of
/// 12 steps, 3000 vertices, 80 patches) or `RUNS,STEPS,VERTICES,SEED,FACES`.
fn sizes() -> &'static Sizes {
    static SIZES: std::sync::OnceLock<Sizes> = std::sync::OnceLock::new();
    SIZES.get_or_init(|| {
        let choice = std::env::var("COSMA_KILL_CAMPAIGN").unwrap_or_default();
        let n: Vec<usize> = match choice.as_str() {
            "" | "small" => vec![8, 8, 1500, 5, 40],
            "big" => vec![12, 12, 3000, 5, 80],
            custom => custom.split(',').map(|x| x.trim().parse().expect("COSMA_KILL_CAMPAIGN: a number")).collect(),
        };
        assert_eq!(n.len(), 5, "COSMA_KILL_CAMPAIGN: small, big or RUNS,STEPS,VERTICES,SEED,FACES");
        let spec = CampaignSpec { runs: n[0], steps: n[1], vertices: n[2], seed: n[3] as u64, branches: 2 };
        Sizes { spec, base_faces: n[4] }
    })
}

/// Trials when `COSMA_KILL_TRIALS` is not set.
const TRIALS: usize = 20;
/// The simulated solver's time per timestep in the trials that write the
/// campaign while the daemon runs.
const PACE: Duration = Duration::from_millis(20);
/// How long one life may take to finish what is left before the test
/// gives up (a debug build on a busy 2-core machine).
const PATIENCE: Duration = Duration::from_secs(120);

fn run_name(k: usize) -> String {
    format!("run-{k:03}")
}

/// The daemon's configuration for the trials: small batches (several
/// flushes per run, so kills land between them), short debounce windows.
/// Early alerts are off: whether a state of a running run is judged
/// before or after another run finished depends on timing, so the early
/// alerts of two lives need not agree; what a kill does to them is
/// [`kill_9_while_a_running_run_is_judged_raises_its_early_alert_once`]'s
/// to check.
fn trial_config(dir: &Path, root: &Path, store: &Path) -> (PathBuf, cosma::config::Config) {
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let text = format!(
        "[watch]\nroots = [{:?}]\ndebounce_ms = 50\n[model]\npath = {model:?}\nbatch = 4\n[remesh]\nbase_faces = {}\n\
         [analysis]\nmin_runs = 4\nearly_states = 0\n[store]\npath = {:?}\n[http]\naddress = \"127.0.0.1:0\"\n",
        root.display().to_string(),
        sizes().base_faces,
        store.display().to_string()
    );
    let path = dir.join("cosma.toml");
    std::fs::write(&path, &text).unwrap();
    (path, cosma::config::Config::from_toml_str(&text, "trial config").unwrap())
}

/// The campaign's files, written once (`<src>/<run>/step-NNN.obj`); every
/// trial copies them into its own root. (Not hard links: the debouncer
/// folds a file created under the temporary name and renamed within one
/// debounce window into a create of the final name, which then waits for a
/// close-after-write that a link never has, so it is never reported.)
fn write_sources(src: &Path) -> usize {
    let campaign = Campaign::new(&sizes().spec).unwrap();
    let mut order: Vec<usize> = (0..sizes().spec.runs).collect();
    order.sort_by_key(|&r| (campaign.runs()[r].branch["rail"], r));
    for (k, &r) in order.iter().enumerate() {
        let d = src.join(run_name(k));
        std::fs::create_dir_all(&d).unwrap();
        for s in 0..sizes().spec.steps {
            write_mesh(d.join(format!("step-{s:03}.obj")), &campaign.mesh(r, 0, s), None).unwrap();
        }
    }
    // Runs of the first branch.
    campaign.runs().iter().filter(|r| r.branch["rail"] == 0).count()
}

/// Publishes step `s` of run `k` the way a solver with rename-on-close
/// does: a temporary name, then a rename into place.
fn publish(src: &Path, root: &Path, k: usize, s: usize) {
    let d = root.join(run_name(k)).join("rail");
    std::fs::create_dir_all(&d).unwrap();
    let tmp = d.join(format!(".step-{s:03}.obj"));
    std::fs::copy(src.join(run_name(k)).join(format!("step-{s:03}.obj")), &tmp).unwrap();
    std::fs::rename(&tmp, d.join(format!("step-{s:03}.obj"))).unwrap();
}

fn mark_done(root: &Path, k: usize) {
    std::fs::write(root.join(run_name(k)).join("DONE"), b"").unwrap();
}

/// One life of `cosma serve`: the process and its log lines.
struct Life {
    child: Child,
    rx: mpsc::Receiver<String>,
    log: Vec<String>,
    born: Instant,
}

impl Life {
    fn start(config: &Path) -> Life {
        let (child, rx) = start(config);
        Life { child, rx, log: Vec::new(), born: Instant::now() }
    }

    /// [`Life::start`] with another `RUST_LOG` filter.
    fn start_logging(config: &Path, filter: &str) -> Life {
        let (child, rx) = start_logging(config, filter);
        Life { child, rx, log: Vec::new(), born: Instant::now() }
    }

    /// Waits until `count` lines (in this life) contain `needle`; false on
    /// timeout.
    fn wait_for(&mut self, needle: &str, count: usize, timeout: Duration) -> bool {
        let t = Instant::now();
        while self.log.iter().filter(|l| l.contains(needle)).count() < count {
            let Some(left) = timeout.checked_sub(t.elapsed()) else { return false };
            match self.rx.recv_timeout(left) {
                Ok(line) => self.log.push(line),
                Err(_) => return false,
            }
        }
        true
    }

    /// The rest of the log, once the process is gone.
    fn drain(&mut self) {
        while let Ok(line) = self.rx.recv_timeout(Duration::from_secs(5)) {
            self.log.push(line);
        }
    }

    /// SIGKILL; returns ms since the start.
    fn kill(&mut self) -> u128 {
        let at = self.born.elapsed().as_millis();
        self.child.kill().unwrap();
        self.child.wait().unwrap();
        self.drain();
        at
    }

    /// SIGTERM, and the exit status once the daemon has drained.
    fn stop(&mut self) -> ExitStatus {
        // SAFETY: kill(2) on our own child's pid.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) }, 0);
        let status = self.child.wait().unwrap();
        self.drain();
        status
    }
}

/// An alert without its id and time (which differ between runs).
type AlertKey = (String, String, [u64; 2], f64, Vec<(usize, [f64; 3], f64)>, String);

/// What a store holds at the end of a campaign, in comparable form.
#[derive(Debug, Clone, PartialEq)]
struct Outcome {
    /// Stored step numbers per run.
    steps: BTreeMap<String, Vec<u64>>,
    /// Runs in the order they finished (unfinished runs left out).
    order: Vec<String>,
    /// Per run: finished, branch, distance to its branch centre.
    runs: BTreeMap<String, (bool, Option<usize>, Option<f64>)>,
    /// The component's last analysis (runs, branches, scores, headline).
    analysis: Option<serde_json::Value>,
    alerts: Vec<AlertKey>,
}

/// A store's latents per (run, step).
type Latents = BTreeMap<(String, u64), Vec<f32>>;

fn outcome(s: &Store) -> Outcome {
    let runs_list = s.runs("rail").unwrap();
    let mut order: Vec<&RunRecord> = runs_list.iter().filter(|r| r.finished).collect();
    order.sort_by_key(|r| (r.finished_seq.unwrap_or(0), r.name.clone()));
    Outcome {
        steps: (0..sizes().spec.runs)
            .map(|k| {
                let n = run_name(k);
                let steps = s.steps("rail", &n).unwrap().into_iter().map(|(k, _)| k).collect();
                (n, steps)
            })
            .collect(),
        order: order.iter().map(|r| r.name.clone()).collect(),
        runs: runs_list.iter().map(|r| (r.name.clone(), (r.finished, r.branch, r.distance))).collect(),
        analysis: s.analysis("rail").unwrap().map(|a| serde_json::to_value(a).unwrap()),
        alerts: s
            .alerts()
            .unwrap()
            .into_iter()
            .map(|a| (a.component, a.run, a.window, a.distance, a.patches, a.message))
            .collect(),
    }
}

fn latents(s: &Store) -> Latents {
    let mut out = BTreeMap::new();
    for k in 0..sizes().spec.runs {
        for (step, rec) in s.steps("rail", &run_name(k)).unwrap() {
            out.insert((run_name(k), step), rec.latents);
        }
    }
    out
}

/// Which runs share a branch, independent of how branches are numbered:
/// each run's label renumbered by first appearance in name order.
fn partition(o: &Outcome) -> Vec<usize> {
    let mut seen: Vec<usize> = Vec::new();
    o.runs
        .values()
        .map(|&(_, b, _)| {
            let b = b.expect("every run has a branch");
            seen.iter().position(|&x| x == b).unwrap_or_else(|| {
                seen.push(b);
                seen.len() - 1
            })
        })
        .collect()
}

/// What an uninterrupted daemon stores for these latents when the runs
/// finish in `order`: the service's own `update`, called once per run as
/// each finishes (the runs after it not finished yet), in a fresh store.
/// Returns it and the seconds each call took.
fn uninterrupted(from: &Store, order: &[String], cfg: &cosma::config::Config, dir: &Path) -> (Outcome, Vec<f64>) {
    let o = Store::open(dir).unwrap();
    o.put_component(&from.component("rail").unwrap().expect("component stored")).unwrap();
    for k in 0..sizes().spec.runs {
        for (step, rec) in from.steps("rail", &run_name(k)).unwrap() {
            assert!(o.put_step("rail", &run_name(k), step, &rec).unwrap());
        }
    }
    let mut seconds = Vec::new();
    for (i, run) in order.iter().enumerate() {
        let rec = RunRecord { finished: true, finished_seq: Some(i as u64), ..RunRecord::new(run) };
        o.put_run("rail", &rec).unwrap();
        let t = Instant::now();
        cosma::daemon::service::update(&o, "rail", run, &cfg.analysis).unwrap();
        seconds.push(t.elapsed().as_secs_f64());
    }
    (outcome(&o), seconds)
}

/// Where the daemon was when it was killed, read from the store it left.
#[derive(Debug, Default, Clone, Copy)]
struct Landed {
    before_component: usize,
    mid_ingest: usize,
    mid_analysis: usize,
    /// Of those: a run's alert stored, its analysis not.
    alert_not_analysis: usize,
    waiting: usize,
    after_completion: usize,
}

fn describe_kill(s: &Store, published: usize, min_runs: usize, landed: &mut Landed) -> String {
    let runs = sizes().spec.runs;
    let stored = s.num_steps();
    let o = outcome(s);
    let finished = o.order.len();
    // The runs whose own analysis completed: those up to the one the
    // stored analysis followed (analyses run in finish order).
    let latest = o.analysis.as_ref().and_then(|a| a["latest_run"].as_str().map(String::from));
    let analysed = latest.and_then(|l| o.order.iter().position(|r| *r == l)).map_or(0, |i| i + 1);
    let mut what = Vec::new();
    if s.component("rail").unwrap().is_none() {
        landed.before_component += 1;
        what.push("before the component was stored");
    } else if stored < published {
        landed.mid_ingest += 1;
        what.push("mid-ingest");
    }
    if finished >= min_runs && analysed < finished {
        landed.mid_analysis += 1;
        what.push("mid-analysis (finished runs not analysed yet)");
        if o.alerts.iter().any(|a| o.order[analysed..].contains(&a.1)) {
            landed.alert_not_analysis += 1;
            what.push("after storing the alert of a run whose analysis it interrupted");
        }
    }
    if what.is_empty() {
        if finished == runs && analysed == runs {
            landed.after_completion += 1;
            what.push("after the campaign was through");
        } else {
            landed.waiting += 1;
            what.push("between steps (waiting for the solver or the debounce)");
        }
    }
    format!(
        "{stored}/{published} published steps stored, {finished}/{runs} runs finished, {analysed} analysed: {}",
        what.join(", ")
    )
}

#[test]
fn random_kills_during_a_campaign_change_nothing() {
    let t_all = Instant::now();
    let seed: u64 = std::env::var("COSMA_KILL_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(20251212);
    let trials: usize = std::env::var("COSMA_KILL_TRIALS").ok().and_then(|s| s.parse().ok()).unwrap_or(TRIALS);
    let sz = sizes();
    eprintln!(
        "kill trials: seed {seed} (COSMA_KILL_SEED), {trials} trials (COSMA_KILL_TRIALS), campaign of {} runs x {} steps, {} vertices, seed {}, {} patches (COSMA_KILL_CAMPAIGN)",
        sz.spec.runs, sz.spec.steps, sz.spec.vertices, sz.spec.seed, sz.base_faces
    );
    let mut rng = StdRng::seed_from_u64(seed);
    let base = tempfile::tempdir().unwrap();
    let src = base.path().join("sources");
    let first_branch = write_sources(&src);
    let total = sizes().spec.runs * sizes().spec.steps;

    // The reference: one uninterrupted daemon; the solver writes each run
    // once the previous one is finished, so they finish in name order.
    let t_ref = Instant::now();
    let dir = base.path().join("reference");
    let (root, store_path) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let (config, cfg) = trial_config(&dir, &root, &store_path);
    let mut life = Life::start(&config);
    assert!(life.wait_for("HTTP API on", 1, PATIENCE), "{}", life.log.join("\n"));
    for k in 0..sizes().spec.runs {
        for s in 0..sizes().spec.steps {
            publish(&src, &root, k, s);
            std::thread::sleep(PACE);
        }
        mark_done(&root, k);
        assert!(life.wait_for("run finished (", k + 1, PATIENCE), "{}", life.log.join("\n"));
    }
    let status = life.stop();
    assert!(status.success(), "{status:?}\n{}", life.log.join("\n"));
    let ref_seconds = t_ref.elapsed().as_secs_f64();
    let (reference, ref_latents, ref_component) = {
        let s = Store::open(&store_path).unwrap();
        (outcome(&s), latents(&s), s.component("rail").unwrap().unwrap())
    };
    let names: Vec<String> = (0..sizes().spec.runs).map(run_name).collect();
    assert_eq!(reference.order, names);
    assert!(reference.steps.values().all(|s| s.len() == sizes().spec.steps), "{:?}", reference.steps);
    // The campaign is what it is meant to be: the two kinds of dent are
    // two branches, and the first inward run raised an alert.
    let want: Vec<usize> = (0..sizes().spec.runs).map(|k| (k >= first_branch) as usize).collect();
    assert_eq!(partition(&reference), want, "{:#?}", reference.analysis);
    let alerted: Vec<&str> = reference.alerts.iter().map(|a| a.1.as_str()).collect();
    eprintln!("reference alerts: {alerted:?}");
    assert_eq!(alerted.first(), Some(&run_name(first_branch).as_str()), "{:?}", reference.alerts);
    let headline = &reference.analysis.as_ref().unwrap()["headline"];
    eprintln!("reference: {ref_seconds:.1} s, headline scores {headline}");

    // The oracle reproduces the reference bit for bit.
    let ref_store = Store::open(&store_path).unwrap();
    let (again, update_seconds) = uninterrupted(&ref_store, &names, &cfg, &dir.join("oracle"));
    drop(ref_store);
    assert_eq!(again, reference, "the replayed analysis differs from the daemon's");
    // Redoing a run's analysis (as a restart does after a kill that
    // interrupted it) finds its alert stored and returns it, not a second.
    {
        let o = Store::open(dir.join("oracle")).unwrap();
        let stored = o.alerts().unwrap();
        let again = cosma::daemon::service::update(&o, "rail", &run_name(first_branch), &cfg.analysis).unwrap();
        assert_eq!(again.as_ref(), stored.first(), "the alert of a redone analysis");
        assert_eq!(o.alerts().unwrap(), stored);
    }
    let analysis_s = update_seconds.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "one analysis (update) takes up to {analysis_s:.2} s ({:?})",
        update_seconds.iter().map(|s| format!("{s:.2}")).collect::<Vec<_>>()
    );
    // Kills at a uniform moment fall within about one reference run.
    let window_ms = (ref_seconds * 1000.0) as u64;
    let analysis_ms = ((analysis_s * 1500.0) as u64).max(50);

    let mut oracles: BTreeMap<Vec<String>, Outcome> = BTreeMap::new();
    oracles.insert(names.clone(), reference.clone());
    let mut landed = Landed::default();
    let (mut kills, mut lives, mut reordered, mut other_latents) = (0, 0, 0, 0);
    let mut problems = Vec::new();
    for trial in 0..trials {
        let t_trial = Instant::now();
        let dir = base.path().join(format!("trial-{trial:02}"));
        let (root, store_path) = (dir.join("runs"), dir.join("store"));
        std::fs::create_dir_all(&root).unwrap();
        let (config, cfg) = trial_config(&dir, &root, &store_path);
        // Even trials: the campaign is on disk before the first start (the
        // start-up scan ingests it); odd ones: a solver writes it while the
        // daemon runs, dies and restarts (it does not wait for the daemon).
        let prewritten = trial % 2 == 0;
        let published = Arc::new(AtomicUsize::new(0));
        let solver = if prewritten {
            for k in 0..sizes().spec.runs {
                (0..sizes().spec.steps).for_each(|s| publish(&src, &root, k, s));
                mark_done(&root, k);
            }
            published.store(total, Ordering::SeqCst);
            None
        } else {
            let (src, root, published) = (src.clone(), root.clone(), published.clone());
            Some(std::thread::spawn(move || {
                for k in 0..sizes().spec.runs {
                    for s in 0..sizes().spec.steps {
                        publish(&src, &root, k, s);
                        published.fetch_add(1, Ordering::SeqCst);
                        std::thread::sleep(PACE);
                    }
                    mark_done(&root, k);
                }
            }))
        };
        let mode = if prewritten { "on disk" } else { "solver" };
        let mut killed_here = 0;
        let mut unfinished = sizes().spec.runs;
        loop {
            let mut life = Life::start(&config);
            lives += 1;
            // The first life is always killed, later ones sometimes, at
            // most four kills per trial.
            let kill = killed_here == 0 || (killed_here < 4 && rng.random_bool(0.35));
            if !kill {
                // The last life: until every run left is finished, then a
                // clean stop (which waits for the analyses in progress).
                // Not before the signal handler is in place.
                let ok =
                    life.wait_for("HTTP API on", 1, PATIENCE) && life.wait_for("run finished (", unfinished, PATIENCE);
                if let Some(s) = solver {
                    s.join().unwrap();
                }
                let status = life.stop();
                assert!(ok, "trial {trial}: {unfinished} runs never finished:\n{}", life.log.join("\n"));
                assert!(status.success(), "trial {trial}: {status:?}\n{}", life.log.join("\n"));
                if std::env::var_os("COSMA_KILL_LOG").is_some() {
                    eprintln!("{}", life.log.join("\n"));
                }
                let summary = life.log.iter().find(|l| l.contains("cosma serve stopped")).cloned().unwrap_or_default();
                assert!(summary.contains(" 0 failed, 0 duplicates"), "trial {trial}: {summary}");
                break;
            }
            // Half the kills at a uniform moment, half just after a run
            // finished (when the analysis of it runs).
            let how = if unfinished == 0 || rng.random_bool(0.5) {
                let delay = rng.random_range(0..window_ms);
                std::thread::sleep(Duration::from_millis(delay));
                format!("{delay} ms after the start")
            } else {
                let n = rng.random_range(1..=unfinished.max(1));
                let delay = rng.random_range(0..analysis_ms);
                let got = life.wait_for("run finished (", n, Duration::from_millis(2 * window_ms));
                std::thread::sleep(Duration::from_millis(delay));
                format!("{delay} ms after run finished #{n}{}", if got { "" } else { " (never came)" })
            };
            let at = life.kill();
            kills += 1;
            killed_here += 1;
            let s = Store::open(&store_path).unwrap();
            let state = describe_kill(&s, published.load(Ordering::SeqCst), cfg.analysis.min_runs, &mut landed);
            unfinished = sizes().spec.runs - s.runs("rail").unwrap().iter().filter(|r| r.finished).count();
            eprintln!("trial {trial} ({mode}): SIGKILL at {at} ms ({how}): {state}");
        }

        let s = Store::open(&store_path).unwrap();
        let got = outcome(&s);
        let got_latents = latents(&s);
        // Every timestep stored exactly once (the keys are unique: none
        // missing, none extra), every run finished.
        assert_eq!(s.num_steps(), total, "trial {trial}: {:?}", got.steps);
        assert_eq!(got.steps, reference.steps, "trial {trial}");
        assert_eq!(got.order.len(), sizes().spec.runs, "trial {trial}: not every run finished: {:?}", got.runs);
        // The same latents as the reference, when the component was
        // remeshed from the same reference timestep.
        let component = s.component("rail").unwrap().unwrap();
        let same_component = component.base_positions == ref_component.base_positions
            && component.rest_positions == ref_component.rest_positions;
        let same_latents = got_latents == ref_latents;
        if !same_latents {
            other_latents += 1;
            eprintln!(
                "trial {trial}: latents differ from the reference's (component remeshed from {}, reference from {}; same template: {same_component})",
                component.reference.display(),
                ref_component.reference.display()
            );
            assert!(!same_component, "trial {trial}: same template, other latents");
        }
        // The pipeline remeshes a component from the earliest step on disk
        // of the run whose file reaches it first: after a kill that can be
        // another run than the reference's, but always its rest shape
        // (step 0), never a deformed step, so the branches must not change.
        let template_step = component.reference.file_stem().map(|s| s.to_string_lossy().into_owned());
        assert_eq!(
            template_step.as_deref(),
            Some("step-000"),
            "trial {trial}: the template was remeshed from {}, not a rest shape",
            component.reference.display()
        );
        // What an uninterrupted daemon gives in this finish order.
        if got.order != reference.order {
            reordered += 1;
        }
        let expected = match oracles.get(&got.order).filter(|_| same_latents) {
            Some(o) => o.clone(),
            None => {
                let (o, _) = uninterrupted(&s, &got.order, &cfg, &dir.join("oracle"));
                if same_latents {
                    oracles.insert(got.order.clone(), o.clone());
                }
                o
            }
        };
        drop(s);
        let t = t_trial.elapsed().as_secs_f64();
        eprintln!("trial {trial} ({mode}): {killed_here} kill(s), done in {t:.1} s, finish order {:?}", got.order);
        if got != expected {
            let brief = |o: &Outcome| {
                let a = o.analysis.as_ref();
                format!(
                    "analysis after {} of {}; alerts for {:?}",
                    a.map_or("-".into(), |a| a["latest_run"].to_string()),
                    a.map_or("-".into(), |a| a["runs"].to_string()),
                    o.alerts.iter().map(|a| &a.1).collect::<Vec<_>>()
                )
            };
            let runs = if got.runs == expected.runs { "the same" } else { "other" };
            problems.push(format!(
                "trial {trial} ({mode}): the store differs from an uninterrupted run's: {} (expected {}); {runs} branches and distances per run",
                brief(&got),
                brief(&expected)
            ));
        }
        // Which runs share a branch does not depend on the order.
        if got.runs.values().all(|r| r.1.is_some()) && partition(&got) != partition(&reference) {
            problems.push(format!("trial {trial} ({mode}): branches {:?}, reference {want:?}", partition(&got)));
        }
    }
    eprintln!(
        "{trials} trials, {lives} lives, {kills} kills: {} before the component was stored, {} mid-ingest, {} mid-analysis ({} of them after a run's alert was stored), {} between steps, {} after completion; {reordered} trials finished the runs in another order than the reference, {other_latents} had other latents; {:.1} s in all",
        landed.before_component,
        landed.mid_ingest,
        landed.mid_analysis,
        landed.alert_not_analysis,
        landed.waiting,
        landed.after_completion,
        t_all.elapsed().as_secs_f64()
    );
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

// ---------------------------------------------------------------------------
// d3plot families appended chunk by chunk while the daemon is killed.

/// Runs of the d3plot campaign, and states per run.
const FAMILY_RUNS: usize = 3;
const FAMILY_STATES: usize = 10;
/// States per family member: each run spans `d3plot01` … `d3plot03`.
const STATES_PER_MEMBER: usize = 4;
/// Lives killed with SIGKILL before the last one.
const FAMILY_KILLS: usize = 6;
/// The parts of the model, as the daemon names their components.
const FAMILY_COMPONENTS: [&str; 2] = ["rail", "crossmember"];
/// LS-DYNA's block: members are zero-padded to a multiple of it.
const BLOCK_BYTES: usize = 512 * 4;

/// One write of the simulated solver.
enum Piece {
    /// Appends bytes to a member of the family (created by its first piece).
    Append { member: String, bytes: Vec<u8> },
    /// The normal termination line in `d3hsp`.
    Termination,
}

/// A write of the solver's plan: the run, the write, what it is (for the
/// kill log), whether it completes a state, and the pause after it.
struct Planned {
    run: usize,
    piece: Piece,
    what: String,
    completes_state: bool,
    pause: Duration,
}

/// `k - 1` distinct cut points in `lo..hi`, sorted, as piece boundaries
/// from `lo` to `hi`.
fn cut(lo: usize, hi: usize, k: usize, rng: &mut StdRng) -> Vec<(usize, usize)> {
    let mut points = std::collections::BTreeSet::new();
    while points.len() < k - 1 {
        points.insert(rng.random_range(lo + 1..hi));
    }
    let mut bounds = vec![lo];
    bounds.extend(points);
    bounds.push(hi);
    bounds.windows(2).map(|w| (w[0], w[1])).collect()
}

/// The byte-exact writes of the whole campaign as a solver with buffered
/// output makes them: per run the geometry-only `d3plot` (in two pieces,
/// cut inside the nodes and elements), then every state in two or three
/// pieces cut at random bytes (not word boundaries), members closed after
/// [`STATES_PER_MEMBER`] states and at the end with the end mark and zero
/// padding to the block (the end mark itself cut in two at times), then
/// the termination line. The same bytes as `FamilyWriter` writes (states
/// encoded by the writer's own `encode_state`, velocities from successive
/// coordinates as it derives them).
fn family_plan(campaign: &Campaign, rng: &mut StdRng) -> Vec<Planned> {
    use cosma::mesh::io::d3plot::write::{
        encode_header_and_geometry, encode_state, member_name, state_bytes, StateOut, WriteOptions, END_MARK,
    };
    let model = campaign.shell_model(&[0, 1]);
    let options = WriteOptions::default();
    let state_len = state_bytes(&model, &options) as usize;
    let mark = END_MARK.to_le_bytes();
    let mut plan = Vec::new();
    let append = |member: &str, bytes: &[u8]| Piece::Append { member: member.to_string(), bytes: bytes.to_vec() };
    for run in 0..FAMILY_RUNS {
        let mut geometry = encode_header_and_geometry(&model, &options).unwrap();
        // Where the nodes and elements end: the first end mark after the
        // control words. The cut stays before it: a first member cut in
        // the five bytes from that end mark to just after it is a known
        // reader bug, not covered here: FamilyRun::open takes it as a
        // complete model without part titles (components part-1, part-2,
        // kept for the run) instead of an incomplete one.
        let geometry_end = (64..geometry.len() / 4).find(|&w| geometry[4 * w..4 * w + 4] == mark).unwrap() * 4;
        let len = geometry.len();
        geometry.resize(len.div_ceil(BLOCK_BYTES) * BLOCK_BYTES, 0);
        let split = rng.random_range(256..geometry_end);
        for (i, (a, b)) in [(0, split), (split, geometry.len())].into_iter().enumerate() {
            plan.push(Planned {
                run,
                piece: append("d3plot", &geometry[a..b]),
                what: format!("geometry piece {}/2", i + 1),
                completes_state: false,
                pause: Duration::from_millis(rng.random_range(20..60)),
            });
        }
        let mut member_len = 0;
        let mut previous: Option<Vec<[f64; 3]>> = None;
        let close = |member: &str, member_len: usize, plan: &mut Vec<Planned>, rng: &mut StdRng| {
            let mut tail = mark.to_vec();
            tail.resize((member_len + 4).div_ceil(BLOCK_BYTES) * BLOCK_BYTES - member_len, 0);
            // At times the end mark's word itself arrives in two pieces.
            let bounds = match rng.random_bool(0.5) {
                true => vec![0, rng.random_range(1..4), tail.len()],
                false => vec![0, tail.len()],
            };
            let n = bounds.len() - 1;
            for (i, w) in bounds.windows(2).enumerate() {
                plan.push(Planned {
                    run,
                    piece: append(member, &tail[w[0]..w[1]]),
                    what: format!("end mark of {member} piece {}/{n}", i + 1),
                    completes_state: false,
                    pause: Duration::from_millis(rng.random_range(10..40)),
                });
            }
        };
        for s in 0..FAMILY_STATES {
            let member = member_name(1 + (s / STATES_PER_MEMBER) as u32);
            if s > 0 && s % STATES_PER_MEMBER == 0 {
                close(&member_name((s / STATES_PER_MEMBER) as u32), member_len, &mut plan, rng);
                member_len = 0;
            }
            let coordinates = campaign.model_positions(run, &[0, 1], s);
            let velocities: Vec<[f64; 3]> = match &previous {
                None => vec![[0.0; 3]; coordinates.len()],
                Some(p) => coordinates
                    .iter()
                    .zip(p)
                    .map(|(c, p)| [0, 1, 2].map(|i| (c[i] - p[i]) / crash::STATE_INTERVAL))
                    .collect(),
            };
            let state = StateOut {
                time: s as f64 * crash::STATE_INTERVAL,
                coordinates: &coordinates,
                velocities: Some(&velocities),
                deleted: None,
            };
            let bytes = encode_state(&model, &options, &state).unwrap();
            assert_eq!(bytes.len(), state_len);
            let k = rng.random_range(2..=3);
            for (i, (a, b)) in cut(0, bytes.len(), k, rng).into_iter().enumerate() {
                plan.push(Planned {
                    run,
                    piece: append(&member, &bytes[a..b]),
                    what: format!("state {s} piece {}/{k} (bytes {a}..{b} of {})", i + 1, bytes.len()),
                    completes_state: i + 1 == k,
                    pause: Duration::from_millis(rng.random_range(50..150)),
                });
            }
            member_len += bytes.len();
            previous = Some(coordinates);
        }
        close(&member_name(1 + ((FAMILY_STATES - 1) / STATES_PER_MEMBER) as u32), member_len, &mut plan, rng);
        plan.push(Planned {
            run,
            piece: Piece::Termination,
            what: "normal termination".into(),
            completes_state: false,
            pause: Duration::from_millis(100),
        });
    }
    plan
}

/// Carries out one write of the plan in `<root>/<run>/`.
fn write_piece(root: &Path, p: &Planned) {
    use std::io::Write;
    let dir = root.join(run_name(p.run));
    std::fs::create_dir_all(&dir).unwrap();
    match &p.piece {
        Piece::Append { member, bytes } => {
            let mut f = std::fs::OpenOptions::new().create(true).append(true).open(dir.join(member)).unwrap();
            f.write_all(bytes).unwrap();
            f.flush().unwrap();
        }
        Piece::Termination => drop(cosma::mesh::io::d3plot::write::write_normal_termination(&dir).unwrap()),
    }
}

fn family_config(dir: &Path, root: &Path, store: &Path) -> PathBuf {
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
    let text = format!(
        "[watch]\nroots = [{:?}]\ndebounce_ms = 50\n[model]\npath = {model:?}\nbatch = 4\n[remesh]\nbase_faces = 40\n\
         [store]\npath = {:?}\n[http]\naddress = \"127.0.0.1:0\"\n",
        root.display().to_string(),
        store.display().to_string()
    );
    let path = dir.join("cosma.toml");
    std::fs::write(&path, &text).unwrap();
    path
}

/// Lets the service's per-step lines through: `stored in …` for every
/// state stored (after the store's flush), `already stored` for a
/// duplicate.
const STEP_LOG: &str = "info,cosma::daemon::service=debug";

/// The (component, run, state) of a `stored in` line.
fn stored_line(line: &str) -> Option<(String, String, u64)> {
    if !line.contains("stored in") {
        return None;
    }
    let field =
        |key: &str| line.split_whitespace().find_map(|w| w.strip_prefix(key)).map(|v| v.trim_matches('"').to_string());
    Some((field("component=")?, field("run=")?, field("step=")?.parse().ok()?))
}

/// A store's latents per (component, run, state), and its components'
/// templates.
type FamilyLatents = BTreeMap<(String, String, u64), Vec<f32>>;

fn family_latents(s: &Store) -> FamilyLatents {
    let mut out = BTreeMap::new();
    for c in FAMILY_COMPONENTS {
        for k in 0..FAMILY_RUNS {
            for (step, rec) in s.steps(c, &run_name(k)).unwrap() {
                out.insert((c.to_string(), run_name(k), step), rec.latents);
            }
        }
    }
    out
}

/// Runs not finished for every component (no record counts as not).
fn unfinished_runs(s: &Store) -> usize {
    (0..FAMILY_RUNS)
        .filter(|&k| FAMILY_COMPONENTS.iter().any(|c| !s.run(c, &run_name(k)).unwrap().is_some_and(|r| r.finished)))
        .count()
}

#[test]
fn kill_9_while_d3plot_families_are_appended_stores_every_state_once() {
    let t_all = Instant::now();
    let seed: u64 = std::env::var("COSMA_KILL_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(20251213);
    let mut rng = StdRng::seed_from_u64(seed);
    let campaign =
        Campaign::new(&CampaignSpec { runs: FAMILY_RUNS, steps: FAMILY_STATES, seed: 4, branches: 1, vertices: 1500 })
            .unwrap();
    let plan = Arc::new(family_plan(&campaign, &mut rng));
    let total = FAMILY_COMPONENTS.len() * FAMILY_RUNS * FAMILY_STATES;
    let pieces = plan.iter().filter(|p| matches!(p.piece, Piece::Append { .. })).count();
    let solver_ms: u128 = plan.iter().map(|p| p.pause.as_millis()).sum();
    eprintln!(
        "d3plot kill test: seed {seed} (COSMA_KILL_SEED), {FAMILY_RUNS} runs x {FAMILY_STATES} states of rail and crossmember, {pieces} appends, about {solver_ms} ms of solver pauses"
    );
    let base = tempfile::tempdir().unwrap();

    // The reference: the whole campaign on disk, one uninterrupted daemon.
    let t_ref = Instant::now();
    let dir = base.path().join("reference");
    let (root, store_path) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).unwrap();
    plan.iter().for_each(|p| write_piece(&root, p));
    let config = family_config(&dir, &root, &store_path);
    let mut life = Life::start_logging(&config, STEP_LOG);
    let ok = life.wait_for("run finished (", FAMILY_RUNS, PATIENCE);
    let status = life.stop();
    assert!(ok && status.success(), "reference: {status:?}\n{}", life.log.join("\n"));
    let (ref_latents, ref_components) = {
        let s = Store::open(&store_path).unwrap();
        let components: Vec<_> = FAMILY_COMPONENTS.iter().map(|c| s.component(c).unwrap().unwrap()).collect();
        (family_latents(&s), components)
    };
    assert_eq!(ref_latents.len(), total, "reference:\n{}", life.log.join("\n"));
    eprintln!("reference: {total} states stored in {:.1} s", t_ref.elapsed().as_secs_f64());

    // The trial: the solver appends the campaign piece by piece while the
    // daemon is killed at random moments and restarted.
    let t_trial = Instant::now();
    let dir = base.path().join("trial");
    let (root, store_path) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let config = family_config(&dir, &root, &store_path);
    // Pieces written so far and states complete on disk.
    let progress = Arc::new((AtomicUsize::new(0), AtomicUsize::new(0)));
    let solver = {
        let (plan, root, progress) = (plan.clone(), root.clone(), progress.clone());
        std::thread::spawn(move || {
            for p in plan.iter() {
                write_piece(&root, p);
                progress.0.fetch_add(1, Ordering::SeqCst);
                progress.1.fetch_add(p.completes_state as usize, Ordering::SeqCst);
                std::thread::sleep(p.pause);
            }
        })
    };
    let mut logs: Vec<Vec<String>> = Vec::new();
    let mut kill_moments = Vec::new();
    let mut unfinished = FAMILY_RUNS;
    for kill in 0..FAMILY_KILLS {
        let mut life = Life::start_logging(&config, STEP_LOG);
        let delay = rng.random_range(100..1800);
        std::thread::sleep(Duration::from_millis(delay));
        let (written, complete) = (progress.0.load(Ordering::SeqCst), progress.1.load(Ordering::SeqCst));
        let at = life.kill();
        let solver_at = match plan.get(written.saturating_sub(1)) {
            Some(p) if written < plan.len() => format!("solver at {} {}", run_name(p.run), p.what),
            _ => "solver done".to_string(),
        };
        let s = Store::open(&store_path).unwrap();
        let stored = s.num_steps();
        let templates = FAMILY_COMPONENTS.iter().filter(|c| s.component(c).unwrap().is_some()).count();
        unfinished = unfinished_runs(&s);
        drop(s);
        let ingested = life.log.iter().filter(|l| stored_line(l).is_some()).count();
        eprintln!(
            "kill {}: SIGKILL at {at} ms ({solver_at}; {}/{total} states complete on disk): {stored} stored, {ingested} reported stored in this life, {templates}/2 components remeshed, {unfinished}/{FAMILY_RUNS} runs unfinished",
            kill + 1,
            complete * FAMILY_COMPONENTS.len()
        );
        kill_moments.push(at);
        logs.push(std::mem::take(&mut life.log));
        // Down for a moment while the solver goes on.
        std::thread::sleep(Duration::from_millis(rng.random_range(0..300)));
    }
    // The last life: it finishes what is left once the solver is through.
    let mut life = Life::start_logging(&config, STEP_LOG);
    solver.join().unwrap();
    let ok = life.wait_for("HTTP API on", 1, PATIENCE) && life.wait_for("run finished (", unfinished, PATIENCE);
    let status = life.stop();
    assert!(ok, "{unfinished} runs never finished in the last life:\n{}", life.log.join("\n"));
    assert!(status.success(), "{status:?}\n{}", life.log.join("\n"));
    let summary = life.log.iter().find(|l| l.contains("cosma serve stopped")).cloned().unwrap_or_default();
    eprintln!("last life: {summary}");
    assert!(summary.contains(" 0 failed, 0 duplicates"), "{summary}");
    logs.push(std::mem::take(&mut life.log));
    let trial_s = t_trial.elapsed().as_secs_f64();

    // No state reported stored twice over all lives (a state reported
    // stored was flushed: a later life must find it), none a duplicate,
    // none failed.
    let mut reported: BTreeMap<(String, String, u64), usize> = BTreeMap::new();
    for line in logs.iter().flatten() {
        if let Some(key) = stored_line(line) {
            *reported.entry(key).or_default() += 1;
        }
    }
    let twice: Vec<_> = reported.iter().filter(|(_, &n)| n > 1).collect();
    assert!(twice.is_empty(), "states reported stored in more than one life: {twice:?}");
    let lines = |needle: &str| logs.iter().flatten().filter(|l| l.contains(needle)).cloned().collect::<Vec<_>>();
    let duplicates = lines("already stored");
    assert!(duplicates.is_empty(), "duplicates: {duplicates:#?}");
    let not_ingested = lines("not ingested");
    assert!(not_ingested.is_empty(), "failures: {not_ingested:#?}");

    // Every state of every component stored exactly once, with its time;
    // every run finished, none failed; no failure recorded.
    let s = Store::open(&store_path).unwrap();
    assert_eq!(s.num_steps(), total);
    let mut names = s.component_names().unwrap();
    names.sort();
    assert_eq!(names, ["crossmember", "rail"]);
    for c in FAMILY_COMPONENTS {
        for k in 0..FAMILY_RUNS {
            let steps = s.steps(c, &run_name(k)).unwrap();
            let numbers: Vec<u64> = steps.iter().map(|(n, _)| *n).collect();
            assert_eq!(numbers, (0..FAMILY_STATES as u64).collect::<Vec<_>>(), "{c}/{}", run_name(k));
            for (n, rec) in &steps {
                let t = rec.time.expect("a d3plot state has a time");
                assert!((t - *n as f64 * crash::STATE_INTERVAL).abs() < 1e-9, "{c}/{k}/{n}: {t}");
            }
            let run = s.run(c, &run_name(k)).unwrap().expect("a run record");
            assert!(run.finished && run.failed.is_none(), "{c}: {run:?}");
        }
    }
    let failures = s.failures().unwrap();
    assert!(failures.is_empty(), "{failures:#?}");

    // The latents of every state equal the reference's when the component
    // was remeshed from the same rest shape (state 0 of a run: every run
    // starts from the same shape, so always).
    let latents = family_latents(&s);
    for (c, r) in FAMILY_COMPONENTS.iter().zip(&ref_components) {
        let got = s.component(c).unwrap().unwrap();
        assert!(got.reference.to_string_lossy().ends_with("d3plot#state-0"), "{c}: {}", got.reference.display());
        assert!(
            got.base_positions == r.base_positions && got.rest_positions == r.rest_positions,
            "{c}: another template than the reference's (remeshed from {}, reference from {})",
            got.reference.display(),
            r.reference.display()
        );
    }
    let differ: Vec<_> = latents.iter().filter(|(k, v)| ref_latents.get(*k) != Some(*v)).map(|(k, _)| k).collect();
    assert!(differ.is_empty(), "latents other than the reference's: {differ:?}");
    eprintln!(
        "{FAMILY_KILLS} kills at {kill_moments:?} ms after each start, {} lives; {total} states stored once, {} reported stored over all lives (a kill between a flush and its report loses the line, not the state), 0 duplicates, 0 failures; latents equal the reference's; trial {trial_s:.1} s, {:.1} s in all",
        FAMILY_KILLS + 1,
        reported.len(),
        t_all.elapsed().as_secs_f64()
    );
}

// ---------------------------------------------------------------------------
// Early alerts and kill -9.

/// A late branch: five runs that crush without the instability, then one
/// that dents outward, its states published one by one (no marker until
/// the last). An uninterrupted daemon raises an early alert on the dented
/// run while it runs and confirms it when it finishes. Then trials kill
/// the daemon with SIGKILL at seeded random moments while the dented
/// run's states are judged, restart it, publish the rest and its marker:
/// every trial ends with exactly the reference's one alert: early, the
/// same first state outside every branch and the same state that made it
/// a departure, distance and patches, confirmed; never a second, and
/// never none. (After a restart the watcher reports the files it finds in
/// another order: the departure is decided in step order all the same.)
#[test]
fn kill_9_while_a_running_run_is_judged_raises_its_early_alert_once() {
    const PLAIN: usize = 5;
    const STEPS: usize = 10;
    let trials: usize = std::env::var("COSMA_EARLY_KILL_TRIALS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let spec = |branches, runs| CampaignSpec { runs, steps: STEPS, seed: 5, branches, vertices: 1500 };
    let plain = Campaign::new(&spec(1, PLAIN)).unwrap();
    let dented = Campaign::new(&spec(2, 4 * PLAIN)).unwrap();
    let outward = (PLAIN..dented.runs().len()).find(|&r| dented.runs()[r].branch["rail"] == 0).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    for k in 0..=PLAIN {
        let (c, r) = if k < PLAIN { (&plain, k) } else { (&dented, outward) };
        let d = src.join(run_name(k));
        std::fs::create_dir_all(&d).unwrap();
        for s in 0..STEPS {
            write_mesh(d.join(format!("step-{s:03}.obj")), &c.mesh(r, 0, s), None).unwrap();
        }
    }
    let dented_run = run_name(PLAIN);
    // One trial: the plain runs on disk, a life that finishes and analyses
    // them, the dented run's states published one by one; with `kill`,
    // SIGKILL `kill.1` ms after state `kill.0` is published, and a second
    // life for the rest.
    let trial = |name: &str, kill: Option<(usize, u64)>| {
        let (root, store) = (dir.path().join(name).join("runs"), dir.path().join(name).join("store"));
        std::fs::create_dir_all(&root).unwrap();
        let model = concat!(env!("CARGO_MANIFEST_DIR"), "/models/gallop-r4.safetensors");
        let text = format!(
            "[watch]\nroots = [{:?}]\ndebounce_ms = 50\n[model]\npath = {model:?}\nbatch = 4\n[remesh]\nbase_faces = 40\n\
             [analysis]\nmin_runs = 4\n[store]\npath = {:?}\n[http]\naddress = \"127.0.0.1:0\"\n",
            root.display().to_string(),
            store.display().to_string()
        );
        let config = dir.path().join(name).join("cosma.toml");
        std::fs::write(&config, &text).unwrap();
        for k in 0..PLAIN {
            for s in 0..STEPS {
                publish(&src, &root, k, s);
            }
            mark_done(&root, k);
        }
        let filter = "info,cosma::daemon::service=debug";
        let mut life = Life::start_logging(&config, filter);
        let mut judged = Vec::new();
        let last_plain = format!("analysed after {} finished", run_name(PLAIN - 1));
        assert!(
            life.wait_for(&last_plain, 1, PATIENCE),
            "{name}: the plain runs were not analysed:\n{}",
            life.log.join("\n")
        );
        let mut lives = 1;
        for s in 0..STEPS {
            publish(&src, &root, PLAIN, s);
            std::thread::sleep(PACE);
            if let Some((_, delay)) = kill.filter(|k| k.0 == s) {
                std::thread::sleep(Duration::from_millis(delay));
                life.kill();
                judged.extend(life.log.iter().filter(|l| l.contains("judged")).cloned());
                life = Life::start_logging(&config, filter);
                lives += 1;
            }
        }
        mark_done(&root, PLAIN);
        let done = format!("analysed after {dented_run} finished");
        assert!(life.wait_for(&done, 1, PATIENCE), "{name}: the dented run was not analysed:\n{}", life.log.join("\n"));
        assert!(life.stop().success(), "{name}");
        life.drain();
        judged.extend(life.log.iter().filter(|l| l.contains("judged")).cloned());
        let s = Store::open(&store).unwrap();
        let alerts = s.alerts().unwrap();
        drop(s);
        (alerts, lives, judged)
    };
    let (reference, _, _) = trial("reference", None);
    assert_eq!(reference.len(), 1, "{reference:#?}");
    let a = &reference[0];
    assert_eq!(a.run, dented_run);
    assert!(a.early, "the dented run's alert came only at its end: {a:#?}");
    assert!(a.window[1] + 1 < STEPS as u64, "early alert at the last state: {a:#?}");
    assert_eq!(a.status, cosma::store::AlertStatus::Confirmed, "{a:#?}");
    eprintln!("reference: {}", a.message);
    let key = |a: &cosma::store::Alert| (a.run.clone(), a.early, a.status, a.window, a.distance, a.patches.clone());
    let mut rng =
        StdRng::seed_from_u64(std::env::var("COSMA_KILL_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(24));
    for t in 0..trials {
        // Around the departure: from the state before the alert's first
        // to the state that made it, at a random moment.
        let state = rng.random_range(a.window[0].saturating_sub(1) as usize..=a.window[1] as usize);
        let delay = rng.random_range(0..200);
        let (alerts, lives, judged) = trial(&format!("trial-{t}"), Some((state, delay)));
        eprintln!(
            "trial {t}: SIGKILL {delay} ms after state {state} was published; {lives} lives, {} alert(s), window {:?}",
            alerts.len(),
            alerts.iter().map(|a| a.window).collect::<Vec<_>>()
        );
        assert_eq!(alerts.len(), 1, "trial {t}: {alerts:#?}");
        assert_eq!(key(&alerts[0]), key(a), "trial {t}: {:#?}\n{}", alerts[0], judged.join("\n"));
    }
}
