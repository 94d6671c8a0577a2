//! `cosma demo`: the daemon on a temporary directory, fed by a simulated
//! solver that writes a generated crash campaign as LS-DYNA does: one d3plot
//! family per run, states appended one by one while the daemon reads them,
//! the normal termination line in `d3hsp` at the end (with `--obj`: one
//! OBJ file per step, partial writes under temporary names, renames, run
//! markers). The first runs crush without an instability; then runs start
//! to dent, which opens a new deformation branch and fires the alert.

use crate::cli::example::crash::STATE_INTERVAL;
use crate::cli::example::crash::{Campaign, CampaignSpec};
use anyhow::{Context, Result};
use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::mesh::io;
use cosma::mesh::io::d3plot::write::{write_normal_termination, FamilyWriter, WriteOptions};
use cosma::store::{AlertStatus, Store};
use std::io::Write;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// Runs without the instability, then runs that dent. Eight of each:
/// with 5 and 4 the branches' split (patch 40 at 21.9σ) did not beat what
/// 9 runs without branches reach by chance, and with 6 and 6 the chance
/// association of the run noise with the branch made half the rail's
/// patches score 1.0.
const PLAIN: usize = 8;
const DENTED: usize = 8;
const STEPS: usize = 12;

/// Writes one run the way LS-DYNA does: the model (the rail as one shell
/// part) in `d3plot`, then each state appended to the family as the
/// simulation reaches it, then the end mark and the normal termination
/// line in `d3hsp`.
fn solve_d3plot(root: &Path, name: &str, campaign: &Campaign, run: usize, pace: Duration) -> Result<()> {
    let dir = root.join(name);
    let rail = [0];
    let mut family = FamilyWriter::create(&dir, &campaign.shell_model(&rail), &WriteOptions::default())
        .with_context(|| format!("writing {}", dir.display()))?;
    for step in 0..STEPS {
        std::thread::sleep(pace);
        family
            .append_state(step as f64 * STATE_INTERVAL, &campaign.model_positions(run, &rail, step), None)
            .with_context(|| format!("writing {}", dir.display()))?;
    }
    family.finish().with_context(|| format!("writing {}", dir.display()))?;
    write_normal_termination(&dir).with_context(|| format!("writing {}", dir.display()))?;
    Ok(())
}

/// Writes one run the way a careful solver writes mesh files: each step in
/// two halves under a hidden name (a reader that trusted the name would see
/// half a file), renamed into place, then the run's `DONE` marker.
fn solve(root: &Path, name: &str, campaign: &Campaign, run: usize) -> Result<()> {
    let dir = root.join(name).join("rail");
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    for step in 0..STEPS {
        let mut bytes = Vec::new();
        io::write_obj(&campaign.mesh(run, 0, step), &mut bytes)?;
        let tmp = dir.join(format!(".step-{step:03}.obj"));
        let mut f = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        let half = bytes.len() / 2;
        f.write_all(&bytes[..half])?;
        f.flush()?;
        std::thread::sleep(Duration::from_millis(20));
        f.write_all(&bytes[half..])?;
        drop(f);
        std::fs::rename(&tmp, dir.join(format!("step-{step:03}.obj")))?;
    }
    std::fs::write(root.join(name).join("DONE"), b"")?;
    Ok(())
}

/// Which demo `cosma demo` runs, and where.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Output directory (default: cosma-demo in the system temp dir).
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// Refinement level of the basic demos.
    #[arg(long, default_value_t = 4)]
    pub level: u32,
    /// Stop when the simulated campaign is through (else the API stays
    /// up until Ctrl-C).
    #[arg(long)]
    pub once: bool,
    /// The simulated solver writes one OBJ file per step instead of
    /// d3plot families.
    #[arg(long)]
    pub obj: bool,
    /// Instead, the basic demos: example meshes refined and encoded, a
    /// fine rail remeshed, a generated campaign analysed.
    #[arg(long)]
    pub basics: bool,
}

/// Runs the live demo, or with `--basics` the basic demos.
pub fn run_args(args: &DemoArgs) -> Result<()> {
    if args.basics {
        return super::demo_basics::run(args.out.clone(), args.level);
    }
    let dir = args.out.clone().unwrap_or_else(|| std::env::temp_dir().join("cosma-demo"));
    run(&dir, args.once, args.obj)
}

/// `cosma demo`: see the module doc. With `once` it stops when the
/// campaign is through; without, the API stays up until Ctrl-C. With `obj`
/// the solver writes mesh files instead of d3plot families.
pub fn run(out: &Path, once: bool, obj: bool) -> Result<()> {
    // The model before anything is written: else the simulated solver
    // wrote the whole campaign before the daemon said it had none.
    let model = Path::new(super::CRASH_MODEL);
    cosma::model::train::load_model(model, 1).with_context(|| format!("loading {}", model.display()))?;
    let dir = out.join("daemon");
    if dir.exists() {
        std::fs::remove_dir_all(&dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    let (root, store_path) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let toml = format!(
        "[watch]\nroots = [{root:?}]\ndebounce_ms = 200\n[model]\npath = {model:?}\n[analysis]\nmin_runs = 4\n\
         [store]\npath = {store:?}\n[http]\naddress = \"127.0.0.1:{port}\"\n",
        root = root.display().to_string(),
        model = model.display().to_string(),
        store = store_path.display().to_string(),
        port = if once { 0 } else { 8080 },
    );
    let cfg = Config::from_toml_str(&toml, "demo config")?;
    let spec = |branches| CampaignSpec { runs: 4 * (PLAIN + DENTED), steps: STEPS, seed: 7, branches, vertices: 5000 };
    // The same seed: the same mesh and run-to-run noise, with and without
    // the dent.
    let (plain, dented) = (Campaign::new(&spec(1))?, Campaign::new(&spec(2))?);

    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let (done_tx, done_rx) = crossbeam::channel::bounded::<()>(1);
    let service_cfg = cfg.clone();
    let service = std::thread::spawn(move || {
        let mut finished = 0;
        serve(&service_cfg, stop_rx, Arc::new(Counters::default()), move |r| match r {
            Report::Listening { address } => println!("daemon: API on http://{address} (try /components, /alerts)"),
            Report::ComponentReady { component, patches, remeshed: true, seconds } => {
                println!("daemon: component {component} remeshed once: {patches} patches in {seconds:.2} s")
            }
            Report::RunComplete { run, components } => {
                finished += 1;
                let steps: usize = components.iter().map(|(_, n)| n).sum();
                println!("daemon: run {run} finished, {steps} timesteps stored; branches and scores updated");
                if finished == PLAIN + DENTED {
                    let _ = done_tx.send(());
                }
            }
            Report::Alert(a) => match (a.early, a.status) {
                (true, AlertStatus::Raised) => println!("daemon: EARLY ALERT {}", a.message),
                (false, _) => println!("daemon: ALERT {}", a.message),
                (true, AlertStatus::Confirmed) => {
                    println!("daemon: the early alert on {} is confirmed as it finished", a.run)
                }
                (true, AlertStatus::Withdrawn) => {
                    println!("daemon: the early alert on {} is withdrawn as it finished", a.run)
                }
            },
            Report::Failed { path, error } => println!("daemon: could not ingest {}: {error}", path.display()),
            _ => {}
        })
    });
    println!(
        "solver: writing {PLAIN} runs that crush without an instability, then {DENTED} that dent, into {} ({})",
        root.display(),
        if obj { "one OBJ file per step" } else { "one d3plot family per run, states appended as they are computed" }
    );
    // The dented runs all dent outward (branch 0 of the two-branch
    // campaign): one new branch, not two half-branches.
    let outward: Vec<usize> =
        (PLAIN..dented.runs().len()).filter(|&r| dented.runs()[r].branch["rail"] == 0).take(DENTED).collect();
    let order: Vec<(&Campaign, usize, &str)> = (0..PLAIN)
        .map(|r| (&plain, r, "crush"))
        .chain(outward.iter().map(|&r| (&dented, r, "crush and dent outward")))
        .collect();
    for (k, (campaign, r, what)) in order.into_iter().enumerate() {
        let name = format!("run-{k:03}");
        println!("solver: {name} ({what}), {STEPS} steps");
        if obj {
            solve(&root, &name, campaign, r)?;
        } else {
            // The dented runs at a pace the daemon keeps up with, so that
            // their early alert comes while they run (a crash run takes
            // hours; the demo's minutes are seconds).
            let pace = Duration::from_millis(if k < PLAIN { 40 } else { 300 });
            solve_d3plot(&root, &name, campaign, r, pace)?;
        }
        if k >= PLAIN {
            println!("solver: {name} terminated normally");
        }
    }
    let _ = done_rx.recv_timeout(Duration::from_secs(600));
    if !once {
        println!("demo: the campaign is through; the API stays up until Ctrl-C");
        let (tx, rx) = crossbeam::channel::bounded::<()>(1);
        let _ = ctrlc_wait(tx);
        let _ = rx.recv();
    }
    let _ = stop_tx.send(());
    let summary = service.join().map_err(|_| anyhow::anyhow!("the daemon thread panicked"))??;
    println!(
        "daemon: stopped: {} timesteps stored, {} failed, {} duplicates, {} runs finished, {} alert(s)",
        summary.ingested, summary.failed, summary.duplicates, summary.runs_finished, summary.alerts
    );

    // What the engineer reads, from the store the daemon left.
    let store = Store::open(&store_path)?;
    for run in store.runs("rail")? {
        println!("  {}: branch {}", run.name, run.branch.map_or("-".into(), |b| b.to_string()));
    }
    if let Some(a) = store.analysis("rail")? {
        if let Some(h) = &a.headline {
            let mut top: Vec<(usize, f64)> = h.iter().copied().enumerate().filter(|(_, v)| v.is_finite()).collect();
            top.sort_by(|a, b| b.1.total_cmp(&a.1));
            let rec = store.component("rail")?.context("the component is stored")?;
            let centroids = rec.to_component()?.patch_centroids();
            println!("  top-scoring patches (pattern score, centroid):");
            for (p, v) in top.iter().take(5) {
                let c = centroids[*p];
                println!("    patch {p:3}  {v:.3}  ({:.3}, {:.3}, {:.3})", c[0], c[1], c[2]);
            }
        }
    }
    for a in store.alerts()? {
        println!("  alert {}: {}", a.id, a.message);
    }
    drop(store);
    // The pictures, by the same methods over the same files.
    super::analyze::analyze(&super::analyze::AnalyzeArgs {
        dir: root,
        model: model.to_path_buf(),
        components: vec!["rail".into()],
        out: dir.join("analysis"),
        base: None,
        base_faces: cfg.remesh.base_faces,
        frame: super::analyze::FrameArg::Auto,
        window: cfg.analysis.window,
        periodic: false,
        truth: None,
        up: super::analyze::Up::Z,
        batch: cfg.model.batch,
        json: false,
    })
}

/// Sends on `tx` at the first Ctrl-C.
fn ctrlc_wait(tx: crossbeam::channel::Sender<()>) -> std::io::Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    std::thread::spawn(move || {
        rt.block_on(async {
            let _ = tokio::signal::ctrl_c().await;
        });
        let _ = tx.send(());
    });
    Ok(())
}
