//! The cluster's ingest worker (`cosma::cluster::Worker`) against a real
//! `nats-server` (see `common/nats.rs`), on a small generated crash
//! campaign: one behaviour or failure mode per test.

#[path = "common/nats.rs"]
mod nats;

#[path = "../src/cli/example/crash.rs"]
#[allow(dead_code)]
mod crash;

use cosma::cluster::{Bus, Claim, Location, Outcome, StateMessage, Worker, WorkerError, WorkerOptions};
use cosma::component::{Component, ComponentEncoder, Preparation};
use cosma::mesh::io::{read_mesh, write_mesh};
use cosma::model::train::load_model;
use cosma::model::Cosma;
use cosma::semireg::RemeshOptions;
use cosma::store::{component_bytes, component_from_bytes, step_from_bytes, ComponentRecord};
use crash::{Campaign, CampaignSpec};
use nats::NatsServer;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

const COMPONENT: &str = "rail";

/// Redelivery after 1.5 s, so a dead worker's state comes back quickly.
const FAST: &str = "ack_wait_ms = 1500\nrequest_timeout_ms = 2000\n";

/// Longest a test waits for its states.
const PATIENCE: Duration = Duration::from_secs(60);

fn model() -> Cosma {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/crash-r4.safetensors");
    load_model(&path, 1).unwrap().0
}

fn options(id: &str) -> WorkerOptions {
    WorkerOptions {
        id: id.into(),
        remesh: RemeshOptions { base_faces: 40, ..RemeshOptions::default() },
        max_file_bytes: 16 << 20,
        template_wait: Duration::from_secs(30),
        poll: Duration::from_millis(200),
        progress_every: Duration::from_millis(500),
    }
}

async fn worker(bus: &Arc<Bus>, id: &str) -> Worker {
    Worker::new(Arc::clone(bus), model(), options(id)).await.unwrap()
}

/// The state of the mesh file at `path`.
fn state(path: &Path, run: &str, step: u32) -> StateMessage {
    let size = std::fs::metadata(path).unwrap().len();
    StateMessage {
        component: COMPONENT.into(),
        run: run.into(),
        step,
        path: path.to_str().unwrap().into(),
        location: Location::Bytes { offset: 0, len: size },
        size,
    }
}

/// A campaign of `runs` runs of `steps` steps of the rail (about 1,000
/// vertices) written as OBJ files under `dir`; its states, run by run.
fn campaign(dir: &Path, runs: usize, steps: usize) -> Vec<(StateMessage, PathBuf)> {
    let c = Campaign::new(&CampaignSpec { runs, steps, seed: 5, branches: 2, vertices: 1000 }).unwrap();
    let mut states = Vec::new();
    for run in 0..runs {
        let name = format!("run-{run}");
        let d = dir.join(&name).join(COMPONENT);
        std::fs::create_dir_all(&d).unwrap();
        for step in 0..steps {
            let path = d.join(format!("{}.obj", Campaign::step_name(step)));
            write_mesh(&path, &c.mesh(run, 0, step), None).unwrap();
            states.push((state(&path, &name, step as u32), path));
        }
    }
    states
}

async fn publish(bus: &Bus, states: &[(StateMessage, PathBuf)]) {
    for (s, _) in states {
        bus.publish_state(s).await.unwrap();
    }
}

/// Steps `worker` until `want` states are stored or terminated; its
/// outcomes other than idle.
async fn work(worker: &mut Worker, want: usize) -> Vec<Outcome> {
    let start = Instant::now();
    let mut outcomes = Vec::new();
    while outcomes.iter().filter(|o| matches!(o, Outcome::Stored { .. } | Outcome::Terminated { .. })).count() < want {
        assert!(start.elapsed() < PATIENCE, "only {outcomes:?} after {PATIENCE:?}");
        match worker.step().await.unwrap() {
            Outcome::Idle => {}
            o => outcomes.push(o),
        }
    }
    outcomes
}

/// What one node gives for the step at `path` from the template stored in
/// the bucket: the latents, bit for bit.
async fn single_node_latents(bus: &Bus, model: &Cosma, path: &Path) -> Vec<u32> {
    let record = bus.template(COMPONENT).await.unwrap().expect("a template in the bucket");
    let component = component_from_bytes(COMPONENT, &record).unwrap().to_component().unwrap();
    let mut enc = ComponentEncoder::new(model, component).unwrap();
    enc.push((), &read_mesh(path).unwrap()).unwrap();
    let latents = enc.encode_pending().encoded.unwrap().swap_remove(0).latents;
    latents.iter().map(|v| v.to_bits()).collect()
}

/// The latents stored for `s`, bit for bit, after checking the rest of its
/// step record.
async fn stored_latents(bus: &Bus, s: &StateMessage) -> Vec<u32> {
    let bytes = bus.latents(&s.component, &s.run, s.step).await.unwrap().unwrap_or_else(|| panic!("no latents: {s:?}"));
    let rec = step_from_bytes("test", &bytes).unwrap();
    assert_eq!(
        (rec.size, rec.source.to_str().unwrap(), rec.time, rec.deleted_area),
        (s.size, s.path.as_str(), None, None)
    );
    rec.latents.iter().map(|v| v.to_bits()).collect()
}

fn stored_new(outcomes: &[Outcome]) -> Vec<(String, u32)> {
    outcomes
        .iter()
        .filter_map(|o| match o {
            Outcome::Stored { run, step, again: false, .. } => Some((run.clone(), *step)),
            _ => None,
        })
        .collect()
}

/// Nothing is left for a worker to take.
async fn assert_queue_empty(bus: &Bus) {
    let queue = bus.work_queue().await.unwrap();
    assert!(queue.next(Duration::from_secs(2)).await.unwrap().is_none(), "a state is left in the queue");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_workers_store_the_latents_a_single_node_computes() {
    let Some(server) = NatsServer::start("two_workers_store_the_latents_a_single_node_computes") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 2, 3);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states).await;
    let (mut a, mut b) = (worker(&bus, "w-a").await, worker(&bus, "w-b").await);

    // Both work until every state is stored by one of them.
    let n = states.len();
    let deadline = Instant::now() + PATIENCE;
    let (mut seen_a, mut seen_b) = (Vec::new(), Vec::new());
    loop {
        let stored = stored_new(&seen_a).len() + stored_new(&seen_b).len();
        if stored >= n {
            break;
        }
        assert!(Instant::now() < deadline, "{stored} of {n} stored: {seen_a:?} {seen_b:?}");
        let (oa, ob) = tokio::join!(a.step(), b.step());
        for (o, seen) in [(oa, &mut seen_a), (ob, &mut seen_b)] {
            match o.unwrap() {
                Outcome::Idle => {}
                o @ (Outcome::Stored { .. } | Outcome::Retried { .. }) => seen.push(o),
                o => panic!("{o:?}"),
            }
        }
    }
    assert!(!stored_new(&seen_a).is_empty() && !stored_new(&seen_b).is_empty(), "{seen_a:?} {seen_b:?}");
    let mut all: Vec<(String, u32)> = stored_new(&seen_a).into_iter().chain(stored_new(&seen_b)).collect();
    all.sort();
    let mut want: Vec<(String, u32)> = states.iter().map(|(s, _)| (s.run.clone(), s.step)).collect();
    want.sort();
    assert_eq!(all, want, "each state stored once");
    assert_eq!(a.remeshed() + b.remeshed(), 1, "the template is remeshed once");

    let model = model();
    for (s, path) in &states {
        assert_eq!(stored_latents(&bus, s).await, single_node_latents(&bus, &model, path).await, "{s:?}");
    }
    // Nothing is left to deliver.
    assert_queue_empty(&bus).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_killed_mid_state_has_its_state_redone_by_another() {
    let Some(server) = NatsServer::start("a_worker_killed_mid_state_has_its_state_redone_by_another") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states[..1]).await;

    let dead = worker(&bus, "w-dead").await;
    let taken = dead.take().await.unwrap().expect("the state is delivered");
    let started = Instant::now();
    drop((taken, dead));

    let mut other = worker(&bus, "w-other").await;
    let outcomes = work(&mut other, 1).await;
    assert!(started.elapsed() >= Duration::from_millis(1000), "redelivered before ack_wait: {:?}", started.elapsed());
    assert_eq!(stored_new(&outcomes), vec![("run-0".to_string(), 0)], "{outcomes:?}");
    let (s, path) = &states[0];
    assert_eq!(stored_latents(&bus, s).await, single_node_latents(&bus, &model(), path).await);
    // Acked: not delivered a third time.
    assert_queue_empty(&bus).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_whose_file_is_garbage_is_terminated_and_named() {
    let Some(server) = NatsServer::start("a_state_whose_file_is_garbage_is_terminated_and_named") else { return };
    let dir = tempfile::tempdir().unwrap();
    let mut states = campaign(dir.path(), 1, 2);
    let garbage = dir.path().join("run-0").join(COMPONENT).join("step-002.obj");
    std::fs::write(&garbage, "v 0 0 0\nv 1 0\nf 1 2 9\nSECRET-CONTENTS\n").unwrap();
    states.insert(0, (state(&garbage, "run-0", 2), garbage.clone()));
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states).await;

    let mut w = worker(&bus, "w-1").await;
    let outcomes = work(&mut w, 3).await;
    let terminated: Vec<&WorkerError> = outcomes
        .iter()
        .filter_map(|o| match o {
            Outcome::Terminated { error, .. } => Some(error),
            _ => None,
        })
        .collect();
    assert_eq!(terminated.len(), 1, "{outcomes:?}");
    let message = terminated[0].to_string();
    assert!(matches!(terminated[0], WorkerError::Read { .. }), "{message}");
    assert!(message.contains(garbage.to_str().unwrap()), "{message}");
    assert!(!message.contains("SECRET"), "{message}");
    assert_eq!(stored_new(&outcomes), vec![("run-0".to_string(), 0), ("run-0".to_string(), 1)], "{outcomes:?}");
    assert!(bus.latents(COMPONENT, "run-0", 2).await.unwrap().is_none());
    // Terminated, not tried again.
    assert_queue_empty(&bus).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_waiting_worker_uses_the_template_another_remeshed() {
    let Some(server) = NatsServer::start("a_waiting_worker_uses_the_template_another_remeshed") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    // Another node claims the template first and is still remeshing.
    let Claim::Won { revision } = bus.claim_template(COMPONENT, "w-first").await.unwrap() else {
        panic!("the first claim is taken")
    };
    publish(&bus, &states[1..]).await;
    let mut waiting = worker(&bus, "w-waiting").await;
    let work = tokio::spawn(async move {
        let outcomes = work(&mut waiting, 1).await;
        (outcomes, waiting.remeshed())
    });

    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!(!work.is_finished(), "the worker did not wait for the claimed template");
    let first_path = &states[0].1;
    let options = RemeshOptions { level: model().config().level, ..options("w-first").remesh };
    let (c, _) = Component::prepare(&read_mesh(first_path).unwrap(), Preparation::Remesh(&options)).unwrap();
    let record = component_bytes(&ComponentRecord::of(COMPONENT, first_path.clone(), options.level, &c, 1));
    bus.put_template(COMPONENT, revision, &record).await.unwrap();

    let (outcomes, remeshed) = work.await.unwrap();
    assert_eq!(remeshed, 0, "the waiting worker remeshed");
    assert_eq!(stored_new(&outcomes), vec![("run-0".to_string(), 1)], "{outcomes:?}");
    assert_eq!(bus.template(COMPONENT).await.unwrap().unwrap(), record, "the template was replaced");
    let (s, path) = &states[1];
    assert_eq!(stored_latents(&bus, s).await, single_node_latents(&bus, &model(), path).await);
}

/// The one outcome of working on the single state published.
async fn only_outcome(bus: &Arc<Bus>, s: &StateMessage) -> Outcome {
    bus.publish_state(s).await.unwrap();
    let mut w = worker(bus, "w-1").await;
    let mut outcomes = work(&mut w, 1).await;
    assert_eq!(outcomes.len(), 1, "{outcomes:?}");
    outcomes.remove(0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_redelivered_state_whose_latents_are_stored_counts_as_stored() {
    let Some(server) = NatsServer::start("a_redelivered_state_whose_latents_are_stored_counts_as_stored") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    // A duplicate window of a second, so that the same state can be
    // published again, as a redelivery would bring it.
    let settings = server.cluster(&format!("{FAST}duplicate_window_s = 1\n"));
    let bus = Arc::new(Bus::connect(&settings).await.unwrap());
    // A first worker stored step 0 and died before its ack: its latents
    // are there when the state comes again.
    publish(&bus, &states[..1]).await;
    let mut first = worker(&bus, "w-first").await;
    let d = first.take().await.unwrap().unwrap();
    assert!(matches!(first.handle(d).await.unwrap(), Outcome::Stored { again: false, .. }));
    let (s, _) = &states[0];
    let stored = bus.latents(COMPONENT, &s.run, s.step).await.unwrap().unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    match only_outcome(&bus, s).await {
        Outcome::Stored { again: true, step: 0, .. } => {}
        o => panic!("{o:?}"),
    }
    let now = bus.latents(COMPONENT, &s.run, s.step).await.unwrap().unwrap();
    assert_eq!(now, stored);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_whose_stored_latents_differ_is_terminated_and_named() {
    let Some(server) = NatsServer::start("a_state_whose_stored_latents_differ_is_terminated_and_named") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    let (s, _) = &states[1];
    bus.put_latents(COMPONENT, &s.run, s.step, b"other bytes").await.unwrap();
    match only_outcome(&bus, s).await {
        Outcome::Terminated { error: e @ WorkerError::LatentsDiffer { .. }, .. } => {
            assert_eq!(e.to_string(), "component rail, run run-0, step 1: other latents are stored already");
        }
        o => panic!("{o:?}"),
    }
    assert_eq!(&bus.latents(COMPONENT, &s.run, s.step).await.unwrap().unwrap()[..], b"other bytes");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_state_whose_file_was_rewritten_is_terminated_and_named() {
    let Some(server) = NatsServer::start("a_state_whose_file_was_rewritten_is_terminated_and_named") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    let (s, path) = &states[0];
    let mut text = std::fs::read(path).unwrap();
    text.extend_from_slice(b"# rewritten\n");
    std::fs::write(path, &text).unwrap();
    match only_outcome(&bus, s).await {
        Outcome::Terminated { error: e @ WorkerError::Rewritten { .. }, .. } => {
            assert!(e.to_string().starts_with(&format!("{}: {} bytes", path.display(), text.len())), "{e}");
        }
        o => panic!("{o:?}"),
    }
    assert!(bus.template(COMPONENT).await.unwrap().is_none(), "a template was made from a rewritten file");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_d3plot_state_is_terminated_as_not_supported() {
    let Some(server) = NatsServer::start("a_d3plot_state_is_terminated_as_not_supported") else { return };
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    let s = StateMessage {
        component: COMPONENT.into(),
        run: "run-0".into(),
        step: 2,
        path: "/shared/run-0/d3plot".into(),
        location: Location::D3plotState { index: 2 },
        size: 4096,
    };
    match only_outcome(&bus, &s).await {
        Outcome::Terminated { error: e @ WorkerError::Unsupported { .. }, .. } => {
            assert_eq!(e.to_string(), "/shared/run-0/d3plot: a d3plot state not supported by the cluster worker yet");
        }
        o => panic!("{o:?}"),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_template_that_cannot_be_remeshed_is_made_from_the_next_state() {
    let Some(server) = NatsServer::start("a_template_that_cannot_be_remeshed_is_made_from_the_next_state") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let mut states = campaign(dir.path(), 1, 2);
    // A mesh that parses but has no area to remesh.
    let flat = dir.path().join("run-0").join(COMPONENT).join("step-009.obj");
    std::fs::write(&flat, "v 0 0 0\nv 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\nf 1 3 4\n").unwrap();
    states.insert(0, (state(&flat, "run-0", 9), flat.clone()));
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states).await;

    let mut w = worker(&bus, "w-1").await;
    let started = Instant::now();
    let outcomes = work(&mut w, 3).await;
    match &outcomes[0] {
        Outcome::Terminated { error: e @ WorkerError::Remesh { .. }, .. } => {
            assert!(e.to_string().starts_with(&format!("remeshing component rail from {}: ", flat.display())), "{e}");
        }
        o => panic!("{o:?}"),
    }
    assert_eq!(stored_new(&outcomes), vec![("run-0".to_string(), 0), ("run-0".to_string(), 1)], "{outcomes:?}");
    // Not after waiting template_wait (30 s) for its own claim.
    assert!(started.elapsed() < Duration::from_secs(20), "{:?}", started.elapsed());
    assert_eq!(w.remeshed(), 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_message_that_is_no_state_is_refused_and_the_next_state_stored() {
    let Some(server) = NatsServer::start("a_message_that_is_no_state_is_refused_and_the_next_state_stored") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    let js = async_nats::jetstream::new(async_nats::connect(server.url()).await.unwrap());
    let ack = js.publish(bus.names().subject.clone(), "SECRET{".into()).await.unwrap().await.unwrap();
    publish(&bus, &states[..1]).await;

    let mut w = worker(&bus, "w-1").await;
    let mut outcomes = Vec::new();
    while outcomes.len() < 2 {
        match w.step().await.unwrap() {
            Outcome::Idle => {}
            o => outcomes.push(o),
        }
    }
    match &outcomes[0] {
        Outcome::Refused(e) => {
            let e = e.to_string();
            assert!(e.contains(&format!("stream sequence {}", ack.sequence)) && !e.contains("SECRET"), "{e}");
        }
        o => panic!("{o:?}"),
    }
    assert!(matches!(outcomes[1], Outcome::Stored { step: 0, again: false, .. }), "{outcomes:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_running_worker_stores_states_until_shut_down() {
    let Some(server) = NatsServer::start("a_running_worker_stores_states_until_shut_down") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 3);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states[..2]).await;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let running = tokio::spawn(worker(&bus, "w-1").await.run(async {
        let _ = stopped.await;
    }));

    let start = Instant::now();
    for (s, _) in &states[..2] {
        while bus.latents(&s.component, &s.run, s.step).await.unwrap().is_none() {
            assert!(start.elapsed() < PATIENCE, "{s:?} not stored");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(5), running).await.expect("run ends at shutdown").unwrap();
    // A state published after the shutdown waits for the next worker.
    publish(&bus, &states[2..]).await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(bus.latents(COMPONENT, "run-0", 2).await.unwrap().is_none());
    let queue = bus.work_queue().await.unwrap();
    assert!(queue.next(Duration::from_secs(2)).await.unwrap().is_some());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_worker_goes_on_after_the_server_restarts() {
    let Some(mut server) = NatsServer::start("a_worker_goes_on_after_the_server_restarts") else { return };
    let dir = tempfile::tempdir().unwrap();
    let states = campaign(dir.path(), 1, 2);
    let bus = Arc::new(Bus::connect(&server.cluster(FAST)).await.unwrap());
    publish(&bus, &states[..1]).await;
    let mut w = worker(&bus, "w-1").await;
    assert_eq!(stored_new(&work(&mut w, 1).await), vec![("run-0".to_string(), 0)]);

    // File storage: the stream, the consumer and the buckets survive.
    server.restart();
    let start = Instant::now();
    while bus.publish_state(&states[1].0).await.is_err() {
        assert!(start.elapsed() < PATIENCE, "the client did not reconnect");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let mut outcomes = Vec::new();
    while stored_new(&outcomes).is_empty() {
        assert!(start.elapsed() < PATIENCE, "{outcomes:?}");
        match w.step().await {
            Ok(Outcome::Idle) | Err(WorkerError::Bus(_)) => {}
            Ok(o) => outcomes.push(o),
            Err(e) => panic!("{e}"),
        }
    }
    assert_eq!(stored_new(&outcomes), vec![("run-0".to_string(), 1)], "{outcomes:?}");
    assert_eq!(w.remeshed(), 1, "the template was made again");
}
