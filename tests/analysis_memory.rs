//! The analyst's memory changes no answer: a campaign's runs finishing one
//! by one, each update judged and analysed with what the analyst kept of
//! the previous one (`update_with`), store exactly what updates reading
//! every latent from the store again (`update`) store, after every run;
//! and the last analysis is the batch analysis of every run in finishing
//! order (what `cosma analyze` computes from the same latents).

use cosma::analysis::{Embeddings, RunEmbedding};
use cosma::daemon::service::{update, update_with, Memory};
use cosma::store::{Alert, AnalysisRecord, ComponentRecord, RunRecord, StepRecord, Store};
use rand::{Rng, SeedableRng};

const PATCHES: usize = 12;
const LATENT: usize = 4;
const STEPS: usize = 8;

/// Run names in finishing order: two branches (patch 0 ends at +10 or
/// -10), and run "odd-10" that moves patch 2 away from step 5 on.
fn names() -> Vec<String> {
    (0..14).map(|r| if r == 10 { "odd-10".to_string() } else { format!("{}-{r:02}", ["a", "b"][r % 2]) }).collect()
}

fn latents(name: &str, rng: &mut rand::rngs::StdRng) -> Vec<Vec<f32>> {
    (0..STEPS)
        .map(|s| {
            let late = s as f32 / (STEPS - 1) as f32;
            (0..PATCHES * LATENT)
                .map(|i| {
                    let p = i / LATENT;
                    let branch = match (p, name.starts_with('b')) {
                        (0, false) => 10.0 * late,
                        (0, true) => -10.0 * late,
                        _ => 0.0,
                    };
                    let kick = if name.starts_with("odd") && p == 2 && s >= 5 { 3.0 } else { 0.0 };
                    branch + kick + rng.random_range(-0.05..0.05)
                })
                .collect()
        })
        .collect()
}

/// A flat strip of `PATCHES` triangles, subdivided once.
fn component(name: &str) -> ComponentRecord {
    let quads = PATCHES / 2;
    let positions: Vec<[f64; 3]> = (0..=quads).flat_map(|i| [[i as f64, 0.0, 0.0], [i as f64, 1.0, 0.0]]).collect();
    let faces: Vec<[u32; 3]> =
        (0..quads as u32).flat_map(|i| [[2 * i, 2 * i + 2, 2 * i + 1], [2 * i + 1, 2 * i + 2, 2 * i + 3]]).collect();
    let base = cosma::mesh::TriMesh { positions, faces };
    let (_, rest) = cosma::semireg::subdivide(&base, 1).unwrap();
    let frame = cosma::component::Frame::unit_box(&rest);
    let c = cosma::component::Component::semi_regular(&rest, &base, Some(1), frame).unwrap();
    ComponentRecord::of(name, "generated".into(), 1, &c, 0)
}

fn step(latents: &[f32]) -> StepRecord {
    StepRecord {
        latents: latents.to_vec(),
        size: 0,
        mtime_ns: 0,
        source: "generated".into(),
        time: None,
        deleted_area: None,
    }
}

/// A store holding `components` with every run's steps, no run finished.
fn campaign(dir: &std::path::Path, components: &[&str]) -> Store {
    let store = Store::open(dir).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    for c in components {
        store.put_component(&component(c)).unwrap();
        for name in names() {
            for (s, l) in latents(&name, &mut rng).iter().enumerate() {
                store.put_step(c, &name, 10 * s as u64, &step(l)).unwrap();
            }
            store.put_run(c, &RunRecord::new(&name)).unwrap();
        }
    }
    store
}

/// What one update left, as the JSON it is stored as (a NaN, which no
/// value equals, is null there): the alerts (stamped at 0: the clock is
/// not an answer), the analysis and every run's branch and distance.
fn state(store: &Store, c: &str) -> String {
    let alerts: Vec<Alert> = store.alerts().unwrap().into_iter().map(|a| Alert { time: 0, ..a }).collect();
    let runs: Vec<_> = store.runs(c).unwrap().into_iter().map(|r| (r.name, r.branch, r.distance)).collect();
    serde_json::to_string(&(alerts, store.analysis(c).unwrap(), runs)).unwrap()
}

fn json(a: &Option<AnalysisRecord>) -> String {
    serde_json::to_string(a).unwrap()
}

fn finish(store: &Store, c: &str, i: usize) -> String {
    let name = names()[i].clone();
    store.put_run(c, &RunRecord { finished: true, finished_seq: Some(i as u64), ..RunRecord::new(&name) }).unwrap();
    name
}

#[test]
fn an_update_from_memory_stores_what_an_update_from_the_store_does() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = cosma::config::Config::default().analysis;
    let (fresh, kept) = (campaign(a.path(), &["rail"]), campaign(b.path(), &["rail"]));
    let mut memory = Memory::new(1 << 30);
    let mut alerts = 0;
    for i in 0..names().len() {
        let run = finish(&fresh, "rail", i);
        finish(&kept, "rail", i);
        let x = update(&fresh, "rail", &run, &cfg).unwrap().map(|a| Alert { time: 0, ..a });
        let y = update_with(&kept, &mut memory, "rail", &run, &cfg).unwrap().map(|a| Alert { time: 0, ..a });
        assert_eq!(x, y, "the alert after {run}");
        alerts += usize::from(x.is_some());
        assert_eq!(state(&fresh, "rail"), state(&kept, "rail"), "the store after {run}");
    }
    // The campaign is a real one for the judgement: the odd run's alert.
    assert_eq!(alerts, 1);
    assert_eq!(memory.components(), 1);

    // The batch analysis of every run in finishing order.
    let mut emb = Embeddings::new(PATCHES, LATENT);
    for name in names() {
        let steps = kept.steps("rail", &name).unwrap();
        let ids = steps.iter().map(|(k, _)| *k as u32).collect();
        let latents = steps.into_iter().flat_map(|(_, s)| s.latents).collect();
        emb.push(RunEmbedding::new(name, ids, latents)).unwrap();
    }
    let (batch, _) = cosma::decisions::analyse(names().last().unwrap(), &emb, &cfg).unwrap();
    assert_eq!(json(&kept.analysis("rail").unwrap()), json(&Some(batch)));
}

#[test]
fn a_memory_too_small_for_two_components_keeps_the_one_updated_last_and_answers_the_same() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = cosma::config::Config::default().analysis;
    let (fresh, kept) = (campaign(a.path(), &["rail", "beam"]), campaign(b.path(), &["rail", "beam"]));
    // One component's latents: 14 runs x 8 steps x 12 patches x 4 floats.
    let one = names().len() * STEPS * PATCHES * LATENT * 4;
    let mut memory = Memory::new(one + one / 2);
    for i in 0..names().len() {
        for c in ["rail", "beam"] {
            let run = finish(&fresh, c, i);
            finish(&kept, c, i);
            update(&fresh, c, &run, &cfg).unwrap();
            update_with(&kept, &mut memory, c, &run, &cfg).unwrap();
            assert_eq!(state(&fresh, c), state(&kept, c), "{c} after {run}");
        }
        // Updates start at the fourth run (analysis.min_runs); both
        // components fit while 2 x (i + 1) runs <= 1.5 x 14, up to run 9.
        let expected = match i {
            0..3 => 0,
            3..=9 => 2,
            _ => 1,
        };
        assert_eq!(memory.components(), expected, "components remembered after run {i}");
    }
}

#[test]
fn a_step_stored_for_a_finished_run_is_read_at_the_next_update() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = cosma::config::Config::default().analysis;
    let (fresh, kept) = (campaign(a.path(), &["rail"]), campaign(b.path(), &["rail"]));
    let mut memory = Memory::new(1 << 30);
    for i in 0..8 {
        let run = finish(&fresh, "rail", i);
        finish(&kept, "rail", i);
        update(&fresh, "rail", &run, &cfg).unwrap();
        update_with(&kept, &mut memory, "rail", &run, &cfg).unwrap();
    }
    // A late step of the first run, far from both branches.
    let late = step(&[40.0; PATCHES * LATENT]);
    for s in [&fresh, &kept] {
        s.put_step("rail", &names()[0], 1000, &late).unwrap();
    }
    let run = finish(&fresh, "rail", 8);
    finish(&kept, "rail", 8);
    update(&fresh, "rail", &run, &cfg).unwrap();
    update_with(&kept, &mut memory, "rail", &run, &cfg).unwrap();
    assert_eq!(state(&fresh, "rail"), state(&kept, "rail"));
    let a = kept.analysis("rail").unwrap().unwrap();
    assert_eq!(a.runs.len(), 9);
}
