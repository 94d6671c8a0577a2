//! Variants end to end, in-process: a campaign in which some runs' rail was
//! meshed again (the same tube, other connectivity) and one run's rail is
//! longer. The re-meshed runs are ingested through one stored variant map
//! (latents close to those of the same motion on the original mesh), the
//! longer rail is reported as a new variant and its steps fail with the
//! distance, a damaged step of a known mesh is a plain failure, and a
//! restart reuses the stored measurements instead of building them again.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::store::Store;
use crash::{Campaign, CampaignSpec};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const STEPS: usize = 6;

fn config(root: &Path, store: &Path) -> Config {
    // No branch analysis: this test is about ingest.
    common::daemon_config(root, store, "variant_tolerance = 0.01", "min_runs = 1000", "")
}

use common::{run_failures as failures, wait_for, write_steps};

type Service = (std::thread::JoinHandle<cosma::daemon::service::Summary>, crossbeam::channel::Sender<()>);

fn start(cfg: &Config, reports: &Arc<Mutex<Vec<Report>>>) -> Service {
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let (r2, cfg) = (reports.clone(), cfg.clone());
    let service = std::thread::spawn(move || {
        serve(&cfg, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap()
    });
    (service, stop_tx)
}

fn completed(r: &[Report], run: &str) -> bool {
    r.iter().any(|x| matches!(x, Report::RunComplete { run: n, .. } if n == run))
}

/// (accepted, built, run, distance, tolerance) of every variant report.
fn variants(r: &[Report]) -> Vec<(bool, bool, String, f64, f64)> {
    r.iter()
        .filter_map(|x| match x {
            Report::Variant { accepted, built, run, distance, tolerance, .. } => {
                Some((*accepted, *built, run.clone(), *distance, *tolerance))
            }
            _ => None,
        })
        .collect()
}

fn norm(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn a_remeshed_run_is_mapped_onto_the_template_and_a_longer_rail_is_a_new_variant() {
    let t0 = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let plain = Campaign::new(&CampaignSpec { runs: 4, steps: STEPS, seed: 4, branches: 1, vertices: 1500 }).unwrap();
    // The same runs (the same motion of every material point) on a rail
    // meshed again, and on another mesh of a rail 10 % longer (0.66 m).
    let other = plain.remeshed(40);
    let long = plain.remeshed(41);
    let longer = |run, step| {
        let mut m = long.mesh(run, 0, step);
        m.positions.iter_mut().for_each(|p| p[0] *= 1.1);
        m
    };
    let (v0, v1) = (plain.components()[0].rest.num_vertices(), other.components()[0].rest.num_vertices());
    eprintln!("rail: {v0} vertices, re-meshed {v1}, longer {}", long.components()[0].rest.num_vertices());
    assert_ne!(plain.components()[0].rest.faces, other.components()[0].rest.faces);

    // The reference: run-a's rest shape first, alone, so that the template
    // is remeshed from step 0 (the daemon remeshes the first step it sees).
    let cfg = config(&root, &store_path);
    let reports = Arc::new(Mutex::new(Vec::new()));
    write_steps(&root, "run-a", 0..1, false, |s| plain.mesh(0, 0, s));
    let (service, stop) = start(&cfg, &reports);
    let ready = |r: &[Report]| r.iter().any(|x| matches!(x, Report::ComponentReady { remeshed: true, .. }));
    wait_for(&reports, "the rail remeshed", Duration::from_secs(120), ready);
    eprintln!("remeshed after {:.1} s", t0.elapsed().as_secs_f64());
    write_steps(&root, "run-a", 1..STEPS, true, |s| plain.mesh(0, 0, s));
    write_steps(&root, "run-b", 0..STEPS, true, |s| plain.mesh(1, 0, s));
    // run-v: run-b's motion on the re-meshed rail; run-w another run on it
    // whose step 4 is cut short (ten faces missing, as in a truncated file).
    write_steps(&root, "run-v", 0..STEPS, true, |s| other.mesh(1, 0, s));
    write_steps(&root, "run-w", 0..STEPS, true, |s| {
        let mut m = other.mesh(2, 0, s);
        if s == 4 {
            m.faces.truncate(m.faces.len() - 10);
        }
        m
    });
    write_steps(&root, "run-l", 0..STEPS, true, |s| longer(3, s));
    // run-t: the reference's mesh with a damaged step 3 (one vertex short).
    write_steps(&root, "run-t", 0..STEPS, true, |s| {
        let mut m = plain.mesh(2, 0, s);
        if s == 3 {
            let last = m.positions.len() as u32 - 1;
            m.positions.pop();
            m.faces.retain(|f| !f.contains(&last));
        }
        m
    });
    let all_through = |r: &[Report]| {
        ["run-a", "run-b", "run-v", "run-w", "run-t"].iter().all(|run| completed(r, run))
            && failures(r, "run-l").len() == STEPS
    };
    wait_for(&reports, "every run through", Duration::from_secs(300), all_through);
    stop.send(()).unwrap();
    let summary = service.join().unwrap();
    let first_life = t0.elapsed().as_secs_f64();
    let r = reports.lock().unwrap().clone();
    assert_eq!(summary.ingested as usize, 5 * STEPS - 2, "{summary:?}");
    assert_eq!(summary.failed as usize, STEPS + 2, "{r:#?}");

    // Two connectivities met, each measured once: the re-meshed rail is
    // accepted (whichever of its runs came first), the longer one refused.
    let mut v = variants(&r);
    v.sort_by_key(|x| std::cmp::Reverse(x.0));
    assert_eq!(v.len(), 2, "{v:?}");
    let (accepted, refused) = (&v[0], &v[1]);
    assert!(accepted.0 && accepted.1 && (accepted.2 == "run-v" || accepted.2 == "run-w"), "{accepted:?}");
    assert!(!refused.0 && refused.1 && refused.2 == "run-l", "{refused:?}");
    // Tolerance: 1 % of the template's diagonal, sqrt(0.6² + 0.06² + 0.08²)
    // = 0.608. The re-meshed rail lies on the same flat walls (its distance
    // is rounding and the template's fit at the crease lines); the longer
    // one ends 0.06 beyond the template.
    eprintln!("accepted variant: {:.3e} from the template, tolerance {:.3e}", accepted.3, accepted.4);
    eprintln!("refused variant: {:.3e} from the template", refused.3);
    assert!((accepted.4 - 0.00608).abs() < 1e-4, "{accepted:?}");
    assert!(accepted.3 < 0.1 * accepted.4, "{accepted:?}");
    assert!((refused.3 - 0.06).abs() < 1e-3, "{refused:?}");

    let long_fails = failures(&r, "run-l");
    assert_eq!(long_fails.len(), STEPS);
    for e in &long_fails {
        assert!(
            e.starts_with("run run-l of component rail is a new variant: its rest shape is 0.0600 from the template (tolerance 0.00608"),
            "{e}"
        );
    }
    // Damaged steps of known meshes are plain failures, not variants.
    for (run, e) in [("run-t", failures(&r, "run-t")), ("run-w", failures(&r, "run-w"))] {
        assert_eq!(e.len(), 1, "{run}: {e:?}");
        assert!(e[0].contains("a damaged file, not a variant") && !e[0].contains("new variant"), "{run}: {}", e[0]);
    }
    eprintln!("damaged step: {}", failures(&r, "run-t")[0]);

    {
        let store = Store::open(&store_path).unwrap();
        let count = |run| store.count_steps("rail", run).unwrap();
        let counts: Vec<usize> = ["run-a", "run-b", "run-v", "run-w", "run-t", "run-l"].map(count).to_vec();
        assert_eq!(counts, vec![STEPS, STEPS, STEPS, STEPS - 1, STEPS - 1, 0]);
        assert_eq!(store.variants("rail").unwrap().len(), 2);
        // The same motion on two meshes of the rail against two different
        // runs on one mesh, step by step (patch latents as one vector).
        let latents = |run| store.steps("rail", run).unwrap().into_iter().map(|(_, s)| s.latents).collect::<Vec<_>>();
        let (a, b, vv) = (latents("run-a"), latents("run-b"), latents("run-v"));
        for s in 0..STEPS {
            let (remeshed, runs, moved) = (norm(&vv[s], &b[s]), norm(&a[s], &b[s]), norm(&b[s], &b[0]));
            eprintln!(
                "step {s}: |variant - original| {remeshed:.4}, |run-a - run-b| {runs:.4}, |step - rest| {moved:.4}, |latents| {:.4}",
                norm(&b[s], &vec![0.0; b[s].len()])
            );
        }
        let worst = (0..STEPS).map(|s| norm(&vv[s], &b[s])).fold(0.0, f64::max);
        let last = STEPS - 1;
        // Another triangulation changes the latents far less than another
        // run does, and far less than the motion itself.
        assert!(worst < 0.25 * norm(&a[last], &b[last]), "worst {worst}");
        assert!(worst < 0.05 * norm(&b[last], &b[0]), "worst {worst}");
    }

    // Restart: a failed step is not read again while its file is as it
    // was (run-t's damaged step stays in the store's failures, unread),
    // one that changed is (run-l's step 0, written again: refused by the
    // longer rail's measurement, loaded, not rebuilt), and a new run on the
    // re-meshed rail goes through the stored map.
    let t1 = Instant::now();
    write_steps(&root, "run-l", 0..1, true, |s| longer(3, s));
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (service, stop) = start(&cfg, &reports);
    write_steps(&root, "run-x", 0..STEPS, true, |s| other.mesh(3, 0, s));
    let through = |r: &[Report]| completed(r, "run-x") && failures(r, "run-l").len() == 1;
    wait_for(&reports, "the restart", Duration::from_secs(300), through);
    stop.send(()).unwrap();
    let summary = service.join().unwrap();
    let r = reports.lock().unwrap().clone();
    assert_eq!(summary.ingested as usize, STEPS, "{summary:?}");
    assert!(failures(&r, "run-t").is_empty(), "an unchanged failed file was read again: {r:#?}");
    assert!(!r.iter().any(|x| matches!(x, Report::ComponentReady { remeshed: true, .. })));
    let mut v = variants(&r);
    v.sort_by_key(|x| std::cmp::Reverse(x.0));
    assert_eq!(v.iter().map(|x| (x.0, x.1)).collect::<Vec<_>>(), vec![(true, false), (false, false)], "{v:?}");
    let store = Store::open(&store_path).unwrap();
    assert_eq!(store.count_steps("rail", "run-x").unwrap(), STEPS);
    assert_eq!(store.variants("rail").unwrap().len(), 2);
    let listed = store.failures().unwrap();
    assert!(listed.iter().any(|f| f.path.to_string_lossy().contains("run-t")), "{listed:?}");
    eprintln!("first life {first_life:.1} s, restart {:.1} s", t1.elapsed().as_secs_f64());
}
