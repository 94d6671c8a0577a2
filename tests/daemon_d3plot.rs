//! The daemon on LS-DYNA output: a simulated solver appends the states of
//! each run to a d3plot family (the whole model: a rail, a crossmember and
//! a bracket too small to analyse) while the daemon watches. The parts
//! become components, every state of every component is stored exactly
//! once (also across a restart), a run the solver ends with an error is
//! kept out of the branches, and the first run that dents raises the alert.

/// The crash campaign generator of `cosma example`, shared with the binary.
#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

mod common;

use cosma::api::metrics::Counters;
use cosma::config::Config;
use cosma::daemon::pipeline::Report;
use cosma::daemon::service::serve;
use cosma::mesh::io::d3plot::write::{
    write_error_termination, write_normal_termination, FamilyWriter, PartOut, ShellModel, ShellOut, WriteOptions,
};
use cosma::store::Store;
use crash::{Campaign, CampaignSpec, STATE_INTERVAL};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

const STEPS: usize = 8;

/// The campaign's rail and crossmember as parts 1 and 2, and a bracket
/// (part 30, two triangles) that is too small for 40 patches.
fn model(campaign: &Campaign) -> ShellModel {
    let mut m = campaign.shell_model(&[0, 1]);
    let n = m.coordinates.len() as u32;
    m.coordinates.extend_from_slice(&[[1.0, 1.0, 0.0], [1.1, 1.0, 0.0], [1.1, 1.1, 0.0], [1.0, 1.1, 0.0]]);
    m.node_ids = (1..=m.coordinates.len() as i64).collect();
    let id = m.shells.len() as i64 + 1;
    let part = m.parts.len() as u32;
    m.shells.push(ShellOut { id, nodes: [n, n + 1, n + 2, n + 3], part });
    m.parts.push(PartOut { id: 30, title: "Bracket LH".into() });
    m
}

/// How the simulated solver ends a run.
#[derive(Clone, Copy, PartialEq)]
enum End {
    /// End mark, then the normal termination line in `d3hsp`.
    Normal,
    /// End mark only, no log (a family copied without its `d3hsp`).
    MarkOnly,
    /// Half the states, then an error termination.
    Error,
}

/// Appends run `src_run` of `campaign` to `<root>/<name>/d3plot…` state by
/// state, in small members (several per run), then ends it.
fn solve(root: &Path, name: &str, campaign: &Campaign, src_run: usize, end: End) {
    let error = end == End::Error;
    let dir = root.join(name);
    let m = model(campaign);
    let options = WriteOptions { member_words: 40_000, ..WriteOptions::default() };
    let mut w = FamilyWriter::create(&dir, &m, &options).unwrap();
    let bracket = &m.coordinates[m.coordinates.len() - 4..].to_vec();
    let steps = if error { STEPS / 2 } else { STEPS };
    for step in 0..steps {
        let mut c = campaign.model_positions(src_run, &[0, 1], step);
        c.extend_from_slice(bracket);
        w.append_state(step as f64 * STATE_INTERVAL, &c, None).unwrap();
        std::thread::sleep(Duration::from_millis(15));
    }
    w.finish().unwrap();
    match end {
        End::Error => drop(write_error_termination(&dir, "70021 (OTH+21)\nnegative volume in shell 12").unwrap()),
        End::Normal => drop(write_normal_termination(&dir).unwrap()),
        End::MarkOnly => {}
    }
}

fn config(root: &Path, store: &Path) -> Config {
    common::daemon_config(root, store, "", "min_runs = 4", "")
}

use common::wait_for;

type Service = std::thread::JoinHandle<cosma::daemon::service::Summary>;

fn start(cfg: &Config) -> (Arc<Mutex<Vec<Report>>>, crossbeam::channel::Sender<()>, Service) {
    let reports = Arc::new(Mutex::new(Vec::new()));
    let (stop_tx, stop_rx) = crossbeam::channel::bounded::<()>(1);
    let (r2, cfg2) = (reports.clone(), cfg.clone());
    let service = std::thread::spawn(move || {
        serve(&cfg2, stop_rx, Arc::new(Counters::default()), move |r| r2.lock().unwrap().push(r.clone())).unwrap()
    });
    (reports, stop_tx, service)
}

fn finished(n: usize) -> impl Fn(&[Report]) -> bool {
    move |r: &[Report]| r.iter().filter(|x| matches!(x, Report::RunComplete { .. })).count() >= n
}

#[test]
fn daemon_reads_d3plot_families_as_the_solver_appends_them() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let spec = |branches| CampaignSpec { runs: 7, steps: STEPS, seed: 4, branches, vertices: 1500 };
    let plain = Campaign::new(&spec(1)).unwrap();
    let dented = Campaign::new(&spec(2)).unwrap();
    // One run written before the daemon starts: the start-up scan finds it.
    solve(&root, "run-a", &plain, 0, End::Normal);
    let cfg = config(&root, &store_path);
    let (reports, stop, service) = start(&cfg);
    wait_for(&reports, "the scanned run", Duration::from_secs(120), finished(1));
    // Written while the daemon reads them: states appear one by one.
    // run-d has no solver log: its end mark alone finishes it.
    for (name, run, end) in [("run-b", 1, End::Normal), ("run-c", 2, End::Normal), ("run-d", 3, End::MarkOnly)] {
        solve(&root, name, &plain, run, end);
    }
    wait_for(&reports, "four runs", Duration::from_secs(120), finished(4));
    // A run the solver stops with an error: kept, but never judged.
    solve(&root, "run-e", &plain, 4, End::Error);
    wait_for(&reports, "the failed run", Duration::from_secs(120), finished(5));
    solve(&root, "run-z", &dented, 5, End::Normal);
    wait_for(&reports, "the dented run", Duration::from_secs(120), finished(6));
    // The API serves each run with its states' times and deleted area, and
    // the failed run with the solver's error.
    let address = common::api_address(&reports);
    let (status, body) = common::get(address, "/components/crossmember/runs");
    assert!(status.contains("200"), "{status}");
    let runs: serde_json::Value = serde_json::from_str(&body).unwrap();
    let run = |name: &str| runs.as_array().unwrap().iter().find(|r| r["name"] == name).unwrap().clone();
    assert_eq!(run("run-a")["times"].as_array().unwrap().len(), STEPS, "{runs}");
    assert_eq!(run("run-a")["deleted_area"][0], 0.0, "{runs}");
    assert!(run("run-e")["failed"].as_str().unwrap().contains("negative volume"), "{runs}");
    // The dashboard's mesh of a state, read again from the family: the
    // template's faces, moved.
    let mesh = |path: &str| {
        let (status, body) = common::get(address, path);
        assert!(status.contains("200"), "{path}: {status} {body}");
        serde_json::from_str::<cosma::api::types::PartMesh>(&body).unwrap()
    };
    let (rest, state) = (mesh("/components/rail/mesh"), mesh("/components/rail/mesh?run=run-z&step=5"));
    assert_eq!((state.faces.len(), state.positions.len()), (rest.faces.len(), rest.positions.len()));
    let moved = rest.positions.iter().zip(&state.positions).filter(|(a, b)| (*a - *b).abs() > 1e-4).count();
    assert!(moved > rest.positions.len() / 10, "{moved} of {} coordinates moved", rest.positions.len());
    let _ = stop.send(());
    let summary = service.join().unwrap();
    let reports = reports.lock().unwrap().clone();

    // Parts as components; the bracket skipped with its reason, once per run.
    let ready: Vec<&str> = reports
        .iter()
        .filter_map(|r| match r {
            Report::ComponentReady { component, remeshed: true, .. } => Some(component.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(ready.len(), 2, "{ready:?}");
    assert!(ready.contains(&"rail") && ready.contains(&"crossmember"), "{ready:?}");
    let skipped: Vec<&String> = reports
        .iter()
        .filter_map(|r| match r {
            Report::Problem { message, .. } if message.contains("bracket-lh") => Some(message),
            _ => None,
        })
        .collect();
    assert_eq!(skipped.len(), 6, "{skipped:?}");
    assert!(skipped[0].contains("2 triangles, fewer than the 40"), "{skipped:?}");
    let failures: Vec<&Report> = reports.iter().filter(|r| matches!(r, Report::Failed { .. })).collect();
    assert!(failures.is_empty(), "{failures:#?}");

    // Every state of both components stored once: 5 full runs and half of one.
    let expected = 2 * (5 * STEPS + STEPS / 2);
    assert_eq!(summary.ingested as usize, expected);
    let store = Store::open(&store_path).unwrap();
    for c in ["rail", "crossmember"] {
        for run in ["run-a", "run-b", "run-c", "run-d", "run-z"] {
            let steps = store.steps(c, run).unwrap();
            assert_eq!(steps.len(), STEPS, "{c}/{run}");
            // States carry their simulation time.
            let t = steps[3].1.time.expect("a d3plot state has a time");
            assert!((t - 3.0 * STATE_INTERVAL).abs() < 1e-9, "{t}");
            assert_eq!(steps[3].1.deleted_area, Some(0.0));
        }
        let failed = store.run(c, "run-e").unwrap().unwrap();
        assert!(failed.failed.as_deref().unwrap().contains("70021"), "{failed:?}");
        assert_eq!(failed.branch, None, "a failed run is left out of the branches");
    }
    // The dented run opens a new branch of the rail, and only it alerts.
    let alerts = store.alerts().unwrap();
    assert_eq!(alerts.len(), 1, "{alerts:#?}");
    assert_eq!((alerts[0].component.as_str(), alerts[0].run.as_str()), ("rail", "run-z"));
    drop(store);

    // A restart finds everything stored and stores nothing again.
    let (reports, stop, service) = start(&cfg);
    std::thread::sleep(Duration::from_secs(3));
    let _ = stop.send(());
    let again = service.join().unwrap();
    assert_eq!(again.ingested, 0, "{:#?}", reports.lock().unwrap());
}

#[test]
fn a_part_being_remeshed_does_not_hold_up_the_parts_already_remeshed() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    // The rail (24,000 vertices) takes longer to remesh than the
    // crossmember (9,600).
    let campaign =
        Campaign::new(&CampaignSpec { runs: 1, steps: STEPS, seed: 9, branches: 1, vertices: 24_000 }).unwrap();
    solve(&root, "run-a", &campaign, 0, End::Normal);
    let cfg = config(&root, &store_path);
    let (reports, stop, service) = start(&cfg);
    wait_for(&reports, "the run", Duration::from_secs(300), finished(1));
    let _ = stop.send(());
    let summary = service.join().unwrap();
    assert_eq!(summary.ingested as usize, 2 * STEPS);
    let reports = reports.lock().unwrap().clone();
    let position = |what: &dyn Fn(&Report) -> bool| reports.iter().position(what).expect("reported");
    let rail_ready = position(&|r| matches!(r, Report::ComponentReady { component, .. } if component == "rail"));
    let cross_ready =
        position(&|r| matches!(r, Report::ComponentReady { component, .. } if component == "crossmember"));
    let cross_stored = position(&|r| matches!(r, Report::Ingested { component, .. } if component == "crossmember"));
    let seconds = |i: usize| match &reports[i] {
        Report::ComponentReady { seconds, .. } => *seconds,
        _ => unreachable!(),
    };
    eprintln!("remeshing: rail {:.2} s, crossmember {:.2} s", seconds(rail_ready), seconds(cross_ready));
    // Both were remeshed at once, and the crossmember's states were stored
    // while the rail was still being remeshed.
    assert!(cross_ready < rail_ready && cross_stored < rail_ready, "{reports:#?}");
}

/// Writes state `step` of run `src_run` as OpenRadioss's anim_to_vtk does:
/// the whole model in one legacy VTK file, triangles as cells of type 5,
/// `PART_ID` and `EROSION_STATUS` cell arrays (renamed into place).
fn write_vtk_state(dir: &Path, campaign: &Campaign, src_run: usize, step: usize) {
    use std::fmt::Write;
    let mut t = String::from("# vtk DataFile Version 3.0\nvtk output\nASCII\nDATASET UNSTRUCTURED_GRID\n");
    let _ = write!(t, "FIELD FieldData 1\nTIME 1 1 double\n{}\n", step as f64 * STATE_INTERVAL);
    let points = campaign.model_positions(src_run, &[0, 1], step);
    let _ = writeln!(t, "POINTS {} float", points.len());
    for p in &points {
        let _ = writeln!(t, "{} {} {}", p[0] as f32, p[1] as f32, p[2] as f32);
    }
    let (mut cells, mut parts, mut offset) = (Vec::new(), Vec::new(), 0);
    for ci in 0..2 {
        let c = &campaign.components()[ci];
        cells.extend(c.rest.faces.iter().map(|f| f.map(|v| v + offset)));
        parts.extend(std::iter::repeat_n(ci + 1, c.rest.num_faces()));
        offset += c.rest.num_vertices() as u32;
    }
    let _ = writeln!(t, "CELLS {} {}", cells.len(), 4 * cells.len());
    for f in &cells {
        let _ = writeln!(t, "3 {} {} {}", f[0], f[1], f[2]);
    }
    let _ = writeln!(t, "CELL_TYPES {}", cells.len());
    t.push_str(&"5\n".repeat(cells.len()));
    let _ = writeln!(t, "CELL_DATA {}\nSCALARS PART_ID int 1\nLOOKUP_TABLE default", cells.len());
    for p in &parts {
        let _ = writeln!(t, "{p}");
    }
    t.push_str("SCALARS EROSION_STATUS int 1\nLOOKUP_TABLE default\n");
    t.push_str(&"1\n".repeat(cells.len()));
    std::fs::create_dir_all(dir).unwrap();
    let tmp = dir.join(format!(".crashA{:03}.vtk.tmp", step + 1));
    std::fs::write(&tmp, t).unwrap();
    std::fs::rename(&tmp, dir.join(format!("crashA{:03}.vtk", step + 1))).unwrap();
}

#[test]
fn daemon_splits_whole_model_vtk_states_by_part() {
    let dir = tempfile::tempdir().unwrap();
    let (root, store_path) = (dir.path().join("runs"), dir.path().join("store"));
    std::fs::create_dir_all(&root).unwrap();
    let campaign = Campaign::new(&CampaignSpec { runs: 2, steps: 5, seed: 4, branches: 1, vertices: 1500 }).unwrap();
    let cfg = config(&root, &store_path);
    let (reports, stop, service) = start(&cfg);
    for (name, run) in [("run-a", 0), ("run-b", 1)] {
        for step in 0..5 {
            write_vtk_state(&root.join(name), &campaign, run, step);
        }
        std::fs::write(root.join(name).join("DONE"), b"").unwrap();
    }
    wait_for(&reports, "two runs", Duration::from_secs(120), finished(2));
    let _ = stop.send(());
    let summary = service.join().unwrap();
    let failures: Vec<Report> =
        reports.lock().unwrap().iter().filter(|r| matches!(r, Report::Failed { .. })).cloned().collect();
    assert!(failures.is_empty(), "{failures:#?}");
    assert_eq!(summary.ingested, 2 * 2 * 5);
    let store = Store::open(&store_path).unwrap();
    assert_eq!(store.component_names().unwrap(), ["part-1", "part-2"]);
    for c in ["part-1", "part-2"] {
        for run in ["run-a", "run-b"] {
            let steps = store.steps(c, run).unwrap();
            assert_eq!(steps.iter().map(|(s, _)| *s).collect::<Vec<_>>(), [1, 2, 3, 4, 5], "{c}/{run}");
            assert!((steps[2].1.time.unwrap() - 2.0 * STATE_INTERVAL).abs() < 1e-9);
        }
    }
    drop(store);
    // A restart reads the files again but stores nothing twice.
    let (reports, stop, service) = start(&cfg);
    std::thread::sleep(Duration::from_secs(3));
    let _ = stop.send(());
    assert_eq!(service.join().unwrap().ingested, 0, "{:#?}", reports.lock().unwrap());
}
