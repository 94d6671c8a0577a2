//! `cosma bench alerts`: generated crash campaigns through the daemon, the
//! runs written state by state as d3plot families (both components as
//! parts), and every alert the daemon raises checked against the
//! generator's truth: false alarms (at runs' ends and early), whether the
//! first run of every new branch was alerted, and how many states after
//! its deformation first differs the early alert came.
//!
//! Two kinds of campaign: **mixed**, the example's defaults (12 runs x 20
//! steps, the rail's two branches in the generated order) over several
//! seeds; and **late**, runs that crush without the instability followed
//! by runs that dent outward (a branch that opens late, as in the demo).
//! A run is judged once at least `analysis.min_runs` (4) runs have
//! finished with it; the first run of a branch from then on is a new
//! branch and must be alerted; a run of a branch with two runs before it
//! must not be. The second run of a new branch (one run before it, which
//! the branch search cannot make a branch of) is counted on its own.

use super::example::crash::{Campaign, CampaignSpec, STATE_INTERVAL};
use anyhow::{bail, Context, Result};
use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::Daemon;
use cosma::mesh::io::d3plot::write::{write_normal_termination, FamilyWriter, WriteOptions};
use cosma::store::Alert;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which campaigns `cosma bench alerts` runs through the daemon.
#[derive(Debug, clap::Args)]
pub struct BenchAlertsArgs {
    /// Seeds of the mixed campaigns (the example's defaults), comma-separated
    /// (empty: none).
    #[arg(long, default_value = "1,2,3,4,5,6,7,8,9,10", value_parser = seeds)]
    pub mixed: Seeds,
    /// Seeds of the late-branch campaigns, comma-separated (empty: none).
    #[arg(long, default_value = "1,2,3,4,5,6,7,8,9,10", value_parser = seeds)]
    pub late: Seeds,
    /// Runs without the instability before the late branch opens.
    #[arg(long, default_value_t = 8)]
    pub plain: usize,
    /// Runs of the late branch.
    #[arg(long, default_value_t = 3)]
    pub dented: usize,
    /// Timesteps per run.
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// The daemon's model.
    #[arg(long, default_value = super::CRASH_MODEL)]
    pub model: PathBuf,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Campaign seeds.
#[derive(Debug, Clone)]
pub struct Seeds(Vec<u64>);

fn seeds(s: &str) -> Result<Seeds, String> {
    let parts = s.split(',').map(str::trim).filter(|p| !p.is_empty());
    parts.map(|p| p.parse().map_err(|_| format!("{p:?} is not a seed"))).collect::<Result<_, _>>().map(Seeds)
}

/// One run of a campaign as written: which generated run, and its truth.
struct Planned<'a> {
    campaign: &'a Campaign,
    run: usize,
    /// Branch per component.
    branch: BTreeMap<String, usize>,
    /// First state whose shape differs from the runs without the
    /// instability (the rail's onset step + 1), for a run that dents.
    differs: Option<u64>,
}

/// What happened to one run of one component.
#[derive(Debug, Clone, Serialize)]
pub struct RunOutcome {
    /// The campaign (`mixed-S` or `late-S`).
    pub campaign: String,
    /// The component.
    pub component: String,
    /// The run's name.
    pub run: String,
    /// Its position in finishing order.
    pub position: usize,
    /// What the truth says it is: `new` (first run of a branch, judged),
    /// `second` (second run of a new branch), `known` (a branch with two
    /// runs before it) or `unjudged` (fewer runs than an analysis needs).
    pub truth: &'static str,
    /// The alert raised about it, as it stands at the end: `end`, `early`,
    /// `early, confirmed`, `early, withdrawn`; None without one.
    pub alert: Option<String>,
    /// An early alert: the state that made it, and the first state whose
    /// shape differs (dented runs).
    pub early_seen: Option<u64>,
    /// The first state whose shape differs from the plain runs.
    pub differs: Option<u64>,
}

/// The totals the targets are about.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Totals {
    /// Campaigns run.
    pub campaigns: usize,
    /// Runs judged (component runs at or after the `min_runs`-th).
    pub judged: usize,
    /// First runs of new branches, and how many of them were alerted.
    pub new_branches: usize,
    /// New branches alerted (early or at the end, not withdrawn).
    pub new_alerted: usize,
    /// Early alerts on the first run of a new branch.
    pub new_early: usize,
    /// Of those, at most 2 states after the shape first differs and
    /// before the run's last state.
    pub new_early_in_time: usize,
    /// Alerts that stand on runs of known branches: false alarms.
    pub false_alarms: usize,
    /// Early alerts on runs of known branches (withdrawn or not).
    pub false_early: usize,
    /// Alerts on the second run of a new branch.
    pub second_alerted: usize,
}

/// Runs `cosma bench alerts`.
pub fn bench_alerts(args: &BenchAlertsArgs) -> Result<()> {
    // The daemon's log on request (RUST_LOG), as `cosma serve` writes it.
    if let Ok(filter) = tracing_subscriber::EnvFilter::try_from_default_env() {
        let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
    }
    cosma::model::train::load_model(&args.model, 1).with_context(|| format!("loading {}", args.model.display()))?;
    let work = std::env::temp_dir().join(format!("cosma-bench-alerts-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    let result = sweep(args, &work);
    let _ = std::fs::remove_dir_all(&work);
    result
}

fn sweep(args: &BenchAlertsArgs, work: &Path) -> Result<()> {
    let mut outcomes = Vec::new();
    let t = Instant::now();
    for &seed in &args.mixed.0 {
        let c = Campaign::new(&CampaignSpec { steps: args.steps, seed, ..CampaignSpec::default() })?;
        let plan: Vec<Planned> = (0..c.runs().len())
            .map(|r| Planned { campaign: &c, run: r, branch: c.runs()[r].branch.clone(), differs: None })
            .collect();
        outcomes.extend(campaign(&format!("mixed-{seed}"), &plan, args, &work.join(format!("m{seed}")))?);
        progress(args, &outcomes, t);
    }
    for &seed in &args.late.0 {
        let spec = |branches, runs| CampaignSpec { runs, steps: args.steps, seed, branches, vertices: 5000 };
        let plain = Campaign::new(&spec(1, args.plain))?;
        let dented = Campaign::new(&spec(2, 4 * (args.plain + args.dented)))?;
        // Outward dents only: one new branch, not two half-branches.
        let outward: Vec<usize> = (args.plain..dented.runs().len())
            .filter(|&r| dented.runs()[r].branch["rail"] == 0)
            .take(args.dented)
            .collect();
        let mut plan: Vec<Planned> = (0..args.plain)
            .map(|r| Planned {
                campaign: &plain,
                run: r,
                branch: BTreeMap::from([("rail".into(), 0), ("crossmember".into(), 0)]),
                differs: None,
            })
            .collect();
        for &r in &outward {
            plan.push(Planned {
                campaign: &dented,
                run: r,
                branch: BTreeMap::from([("rail".into(), 1), ("crossmember".into(), 0)]),
                differs: dented.runs()[r].onset.get("rail").map(|&o| o as u64 + 1),
            });
        }
        outcomes.extend(campaign(&format!("late-{seed}"), &plan, args, &work.join(format!("l{seed}")))?);
        progress(args, &outcomes, t);
    }
    let totals = totals(&outcomes, args.mixed.0.len() + args.late.0.len(), args.steps as u64);
    if args.json {
        println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "totals": totals, "runs": outcomes }))?);
        return Ok(());
    }
    for o in outcomes.iter().filter(|o| o.alert.is_some() || o.truth == "new") {
        println!(
            "{:<9} {:<11} {} (#{}, {}): {}{}",
            o.campaign,
            o.component,
            o.run,
            o.position,
            o.truth,
            o.alert.as_deref().unwrap_or("NO ALERT"),
            match (o.early_seen, o.differs) {
                (Some(s), Some(d)) => format!(", early at step {s}, shape differs from step {d}"),
                (Some(s), None) => format!(", early at step {s}"),
                _ => String::new(),
            }
        );
    }
    println!(
        "{} campaigns, {} runs judged: new branches alerted {} of {} ({} early, {} of them at most 2 states after the shape differs and before the run's end); false alarms {} (early alerts on known branches {}); second runs of a new branch alerted {}; {:.0} s",
        totals.campaigns,
        totals.judged,
        totals.new_alerted,
        totals.new_branches,
        totals.new_early,
        totals.new_early_in_time,
        totals.false_alarms,
        totals.false_early,
        totals.second_alerted,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn progress(args: &BenchAlertsArgs, outcomes: &[RunOutcome], t: Instant) {
    if !args.json {
        let last = outcomes.last().map_or("", |o| o.campaign.as_str());
        eprintln!("{last} done ({:.0} s)", t.elapsed().as_secs_f64());
    }
}

/// Writes `plan`'s runs one after the other into a daemon's watched root
/// (each run's states appended one by one, the next run once the daemon
/// reported this one finished), then reads the alerts it raised.
fn campaign(name: &str, plan: &[Planned], args: &BenchAlertsArgs, dir: &Path) -> Result<Vec<RunOutcome>> {
    let (root, store) = (dir.join("runs"), dir.join("store"));
    std::fs::create_dir_all(&root).with_context(|| format!("creating {}", root.display()))?;
    let toml = format!(
        "[watch]\nroots = [{root:?}]\ndebounce_ms = 100\n[model]\npath = {model:?}\n[analysis]\nmin_runs = 4\n\
         [store]\npath = {store:?}\n[http]\naddress = \"127.0.0.1:0\"\n",
        root = root.display().to_string(),
        model = args.model.display().to_string(),
        store = store.display().to_string(),
    );
    let cfg = Config::from_toml_str(&toml, "bench config")?;
    let (tx, rx) = crossbeam::channel::unbounded::<Report>();
    let daemon = Daemon::start(&cfg, Arc::new(Counters::default()), move |r: &Report| {
        if matches!(r, Report::RunComplete { .. } | Report::Alert(_) | Report::Failed { .. }) {
            let _ = tx.send(r.clone());
        }
    })?;
    let components = [0, 1];
    let mut alerts: BTreeMap<u64, Alert> = BTreeMap::new();
    let mut names = Vec::new();
    for (k, p) in plan.iter().enumerate() {
        let run = format!("run-{k:03}");
        let family = root.join(&run);
        let mut w = FamilyWriter::create(&family, &p.campaign.shell_model(&components), &WriteOptions::default())
            .with_context(|| format!("writing {}", family.display()))?;
        for step in 0..args.steps {
            w.append_state(step as f64 * STATE_INTERVAL, &p.campaign.model_positions(p.run, &components, step), None)
                .with_context(|| format!("writing {}", family.display()))?;
            std::thread::sleep(Duration::from_millis(5));
        }
        w.finish().with_context(|| format!("writing {}", family.display()))?;
        write_normal_termination(&family).with_context(|| format!("writing {}", family.display()))?;
        let deadline = Instant::now() + Duration::from_secs(300);
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(Report::RunComplete { run: done, .. }) if done == run => break,
                Ok(Report::Alert(a)) => {
                    alerts.insert(a.id, a);
                }
                Ok(Report::Failed { path, error }) => bail!("{name}: {} failed: {error}", path.display()),
                Ok(_) => {}
                Err(_) => bail!("{name}: the daemon did not finish {run} within 5 minutes"),
            }
        }
        names.push(run);
    }
    daemon.shutdown();
    while let Ok(r) = rx.try_recv() {
        if let Report::Alert(a) = r {
            alerts.insert(a.id, a);
        }
    }
    let mut out = Vec::new();
    for component in ["rail", "crossmember"] {
        for (i, (p, run)) in plan.iter().zip(&names).enumerate() {
            let label = p.branch[component];
            let before = plan[..i].iter().filter(|q| q.branch[component] == label).count();
            let truth = match (i + 1 >= 4, before) {
                (false, _) => "unjudged",
                (true, 0) => "new",
                (true, 1) => "second",
                (true, _) => "known",
            };
            let alert = alerts.values().find(|a| a.component == component && &a.run == run);
            out.push(RunOutcome {
                campaign: name.to_string(),
                component: component.to_string(),
                run: run.clone(),
                position: i,
                truth,
                alert: alert.map(|a| a.kind().to_string()),
                early_seen: alert.filter(|a| a.early).map(|a| a.window[1]),
                differs: if component == "rail" { p.differs } else { None },
            });
        }
    }
    Ok(out)
}

/// Counts the outcomes against the truth (`steps` per run).
fn totals(outcomes: &[RunOutcome], campaigns: usize, steps: u64) -> Totals {
    let mut t = Totals { campaigns, ..Totals::default() };
    for o in outcomes {
        let stands = o.alert.as_deref().is_some_and(|a| a != "early, withdrawn");
        t.judged += usize::from(o.truth != "unjudged");
        match o.truth {
            "new" => {
                t.new_branches += 1;
                t.new_alerted += usize::from(stands);
                if let Some(seen) = o.early_seen {
                    t.new_early += 1;
                    let in_time = o.differs.is_none_or(|d| seen <= d + 2) && seen + 1 < steps;
                    t.new_early_in_time += usize::from(in_time);
                }
            }
            "second" => t.second_alerted += usize::from(stands),
            "known" => {
                t.false_alarms += usize::from(stands);
                t.false_early += usize::from(o.early_seen.is_some());
            }
            _ => {}
        }
    }
    t
}
