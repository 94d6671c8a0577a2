//! The watcher on a real file system: notify's events, scans, links,
//! stopping. The decisions themselves are tested without a file system in
//! [`super::completion`]'s tests.

use super::*;
use crate::source::layout::LINK_LEAVES_ROOT;
use crossbeam::channel::Receiver;
use std::io::Write;

const DEBOUNCE: Duration = Duration::from_millis(50);
/// Long enough that nothing is expected to take longer on a busy machine.
const PATIENCE: Duration = Duration::from_secs(3);

fn options(root: &Path, completion: Completion, finished: Finished) -> WatchOptions {
    WatchOptions {
        roots: vec![root.to_path_buf()],
        completion,
        finished,
        debounce: DEBOUNCE,
        scan_on_start: true,
        rescan: None,
    }
}

fn never() -> Finished {
    Finished::Timeout(Duration::from_secs(3600))
}

fn start(opts: WatchOptions, seen: SeenFilter) -> (Watcher, Receiver<WatchEvent>) {
    let (tx, rx) = channel::bounded(16);
    (Watcher::start(opts, seen, nothing_failed(), tx).unwrap(), rx)
}

fn write(path: &Path, bytes: &[u8]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, bytes).unwrap();
}

/// Writes to a temporary name and renames into place, as a careful solver does.
fn publish(path: &Path, bytes: &[u8]) {
    let tmp = path.with_file_name(format!(".{}.tmp", path.file_name().unwrap().to_str().unwrap()));
    write(&tmp, bytes);
    std::fs::rename(tmp, path).unwrap();
}

/// Events until `done` says so (true) or `PATIENCE` runs out (false).
fn until(rx: &Receiver<WatchEvent>, mut done: impl FnMut(&[WatchEvent]) -> bool) -> (Vec<WatchEvent>, bool) {
    let deadline = Instant::now() + PATIENCE;
    let mut got = Vec::new();
    while !done(&got) {
        match rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(event) => got.push(event),
            Err(_) => return (got, false),
        }
    }
    (got, true)
}

/// Everything that arrives within `d`.
fn during(rx: &Receiver<WatchEvent>, d: Duration) -> Vec<WatchEvent> {
    let deadline = Instant::now() + d;
    let mut got = Vec::new();
    while let Ok(event) = rx.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
        got.push(event);
    }
    got
}

fn steps(events: &[WatchEvent]) -> Vec<&StepEvent> {
    events.iter().filter_map(|e| if let WatchEvent::Step(s) = e { Some(s) } else { None }).collect()
}

fn step_ids(events: &[WatchEvent]) -> Vec<(String, String, u64)> {
    steps(events).iter().map(|s| (s.run.clone(), s.component.clone(), s.step)).collect()
}

fn id(run: &str, component: &str, step: u64) -> (String, String, u64) {
    (run.into(), component.into(), step)
}

fn problems(events: &[WatchEvent]) -> Vec<(&Path, &str)> {
    events
        .iter()
        .filter_map(|e| {
            if let WatchEvent::Problem { path, message } = e {
                Some((path.as_path(), message.as_str()))
            } else {
                None
            }
        })
        .collect()
}

/// The watcher's thread without notify behind it: no file event ever
/// arrives, as on a network file system written from another host.
fn start_deaf(opts: WatchOptions) -> (Receiver<WatchEvent>, Sender<()>, std::thread::JoinHandle<()>) {
    let (tx, rx) = channel::bounded(16);
    let (stop_tx, stop_rx) = channel::bounded::<()>(0);
    let (raw_tx, raw_rx) = channel::bounded::<DebounceEventResult>(1);
    let roots = opts.roots.clone();
    let mut shell = Shell::new(opts, roots, nothing_seen(), nothing_failed(), tx, stop_rx);
    if shell.scan_on_start() {
        shell.rescan(Instant::now());
    }
    let thread = std::thread::spawn(move || {
        let _raw_tx = raw_tx; // kept open: "no events", not "debouncer gone"
        shell.run(raw_rx)
    });
    (rx, stop_tx, thread)
}

#[test]
fn periodic_rescan_finds_files_that_raised_no_event_once() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    write(&root.join("r1/rail/step-1.obj"), b"one");
    std::thread::sleep(DEBOUNCE * 2);
    let rescan = Duration::from_millis(100);
    let (rx, stop, thread) =
        start_deaf(WatchOptions { rescan: Some(rescan), ..options(&root, Completion::Rename, never()) });
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "start-up scan: {got:?}");
    assert_eq!(step_ids(&got), [id("r1", "rail", 1)]);
    // Written "on another host": only a scan can find it, and it is
    // reported once, though every later scan sees it again.
    write(&root.join("r1/rail/step-2.obj"), b"two");
    write(&root.join("r2/rail/step-1.obj"), b"other run");
    let (got, ok) = until(&rx, |got| steps(got).len() >= 2);
    assert!(ok, "periodic scan: {got:?}");
    let again = during(&rx, rescan * 5);
    let mut ids = step_ids(&got);
    ids.extend(step_ids(&again));
    ids.sort();
    assert_eq!(ids, [id("r1", "rail", 2), id("r2", "rail", 1)], "{got:?} then {again:?}");
    drop(stop);
    thread.join().unwrap();
}

#[test]
fn without_rescan_a_file_that_raised_no_event_is_not_found() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    let (rx, stop, thread) = start_deaf(options(&root, Completion::Rename, never()));
    write(&root.join("r1/rail/step-1.obj"), b"one");
    assert!(steps(&during(&rx, Duration::from_millis(500))).is_empty());
    drop(stop);
    thread.join().unwrap();
}

#[test]
fn startup_scan_finds_earlier_files_in_step_order_and_skips_temporary_names() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    for (name, bytes) in [
        ("r1/rail/step-10.obj", &b"ten"[..]),
        ("r1/rail/step-2.obj", b"two"),
        ("r1/rail/step-1.obj", b"one"),
        ("r1/rail/.step-3.obj", b"hidden"),
        ("r1/rail/step-4.obj.tmp", b"tmp"),
        ("r1/rail/step-5.obj~", b"backup"),
        ("r1/rail/step-6.obj.part", b"part"),
        ("r0/beam/0.ply", b"zero"),
    ] {
        write(&root.join(name), bytes);
    }
    // Written "while the daemon was down".
    std::thread::sleep(DEBOUNCE * 2);
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let (got, ok) = until(&rx, |got| steps(got).len() >= 4);
    assert!(ok, "{got:?}");
    assert_eq!(
        step_ids(&got),
        vec![id("r0", "beam", 0), id("r1", "rail", 1), id("r1", "rail", 2), id("r1", "rail", 10)]
    );
    let s = steps(&got);
    assert_eq!((s[3].path.clone(), s[3].size, s[3].root.clone()), (root.join("r1/rail/step-10.obj"), 3, root.clone()));
    assert!(during(&rx, DEBOUNCE * 4).is_empty(), "temporary names are never reported");
    watcher.stop();
}

#[test]
fn rename_mode_reports_a_slow_write_once_after_the_rename_with_full_size() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    let comp = root.join("r1/rail");
    std::fs::create_dir_all(&comp).unwrap();
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let tmp = comp.join(".step-003.obj.tmp");
    let mut f = std::fs::File::create(&tmp).unwrap();
    f.write_all(&[b'v'; 1000]).unwrap();
    // A pause longer than the debounce window: a debounce-only watcher
    // would report here.
    std::thread::sleep(Duration::from_millis(300));
    f.write_all(&[b'f'; 1000]).unwrap();
    drop(f);
    assert!(steps(&rx.try_iter().collect::<Vec<_>>()).is_empty(), "nothing before the rename");
    std::thread::sleep(DEBOUNCE * 2);
    assert!(steps(&rx.try_iter().collect::<Vec<_>>()).is_empty(), "a closed temporary name is not a step");
    std::fs::rename(&tmp, comp.join("step-003.obj")).unwrap();
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    let s = steps(&got)[0].clone();
    assert_eq!((s.run.as_str(), s.component.as_str(), s.step, s.size), ("r1", "rail", 3, 2000));
    assert_eq!(s.path, comp.join("step-003.obj"));
    assert!(steps(&during(&rx, DEBOUNCE * 4)).is_empty(), "reported once");
    watcher.stop();
}

#[test]
fn rename_mode_takes_a_file_written_in_place_when_it_is_closed() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let mut f = std::fs::File::create(root.join("r1/rail/step-1.obj")).unwrap();
    f.write_all(&[b'v'; 500]).unwrap();
    std::thread::sleep(Duration::from_millis(250));
    assert!(steps(&rx.try_iter().collect::<Vec<_>>()).is_empty(), "still open for writing");
    f.write_all(&[b'f'; 500]).unwrap();
    drop(f);
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    assert_eq!(steps(&got)[0].size, 1000);
    watcher.stop();
}

#[test]
fn settle_mode_reports_a_paused_write_once_after_the_second_half() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    let settle = Duration::from_millis(400);
    let (watcher, rx) = start(options(&root, Completion::Settle(settle), never()), nothing_seen());
    let path = root.join("r1/rail/step-7.vtk");
    let mut f = std::fs::File::create(&path).unwrap();
    f.write_all(&[b'v'; 700]).unwrap();
    std::thread::sleep(Duration::from_millis(150));
    assert!(steps(&rx.try_iter().collect::<Vec<_>>()).is_empty(), "not settled yet");
    f.write_all(&[b'f'; 300]).unwrap();
    drop(f);
    let written = Instant::now();
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    // Unchanged for `settle` since we saw the second half.
    assert!(written.elapsed() >= settle, "reported after {:?}", written.elapsed());
    let s = steps(&got)[0];
    assert_eq!((s.step, s.size, s.path.clone()), (7, 1000, path));
    assert!(steps(&during(&rx, settle)).is_empty(), "reported once");
    watcher.stop();
}

#[test]
fn seen_filter_suppresses_steps_ingested_before_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    for step in 0..3 {
        write(&root.join(format!("r1/rail/step-{step}.obj")), b"mesh");
    }
    std::thread::sleep(DEBOUNCE * 2);
    let (first, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let (got, ok) = until(&rx, |got| steps(got).len() >= 3);
    assert!(ok, "{got:?}");
    // Within one process a step is never sent twice: a change after it
    // was reported is a Problem.
    std::fs::OpenOptions::new().append(true).open(root.join("r1/rail/step-0.obj")).unwrap().write_all(b"more").unwrap();
    let (got, ok) = until(&rx, |got| !problems(got).is_empty());
    assert!(ok, "{got:?}");
    assert!(steps(&got).is_empty(), "{got:?}");
    assert!(problems(&got)[0].1.contains("changed after it was reported"), "{got:?}");
    first.stop();

    // "Restart": the store has steps 0 and 1.
    let (second, rx) = start(options(&root, Completion::Rename, never()), Arc::new(|k: &StepKey| k.step <= 1));
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    assert_eq!(step_ids(&got), vec![id("r1", "rail", 2)]);
    assert!(steps(&during(&rx, DEBOUNCE * 4)).is_empty());
    second.stop();
}

#[test]
fn marker_file_finishes_a_run_after_its_steps() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    std::fs::create_dir_all(root.join("r2/rail")).unwrap();
    let opts = options(&root, Completion::Settle(Duration::from_millis(200)), Finished::Marker("DONE".into()));
    let (watcher, rx) = start(opts, nothing_seen());
    write(&root.join("r1/rail/step-0.obj"), b"zero");
    write(&root.join("r1/rail/step-1.obj"), b"one");
    // The marker right after the last step, while it is still settling.
    write(&root.join("r1/DONE"), b"");
    write(&root.join("r2/rail/step-0.obj"), b"other run");
    let (got, ok) = until(&rx, |got| got.iter().any(|e| matches!(e, WatchEvent::RunFinished { .. })));
    assert!(ok, "{got:?}");
    let later = during(&rx, Duration::from_millis(300));
    let all: Vec<_> = got.iter().chain(&later).cloned().collect();
    let r1 = super::for_run(&all, "r1");
    assert_eq!(r1.len(), 3, "{all:?}");
    assert!(matches!(r1[2], WatchEvent::RunFinished { root: r, run } if *r == root && run == "r1"), "{all:?}");
    assert_eq!(step_ids(&all).iter().filter(|i| i.0 == "r1").count(), 2);
    assert!(!all.iter().any(|e| matches!(e, WatchEvent::RunFinished { run, .. } if run == "r2")), "r2 has no marker");
    watcher.stop();
}

#[test]
fn timeout_finishes_a_run_and_a_late_step_reopens_it() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    let timeout = Duration::from_millis(300);
    let (watcher, rx) = start(options(&root, Completion::Rename, Finished::Timeout(timeout)), nothing_seen());
    publish(&root.join("r1/rail/step-0.obj"), b"zero");
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    let reported = Instant::now();
    let (got, ok) = until(&rx, |got| !got.is_empty());
    assert!(ok && matches!(&got[0], WatchEvent::RunFinished { run, .. } if run == "r1"), "{got:?}");
    assert!(reported.elapsed() >= timeout * 3 / 4, "finished after {:?}", reported.elapsed());

    publish(&root.join("r1/rail/step-1.obj"), b"one");
    let (got, ok) = until(&rx, |got| got.iter().any(|e| matches!(e, WatchEvent::RunFinished { .. })));
    assert!(ok, "{got:?}");
    assert!(matches!(&got[0], WatchEvent::Problem { message, .. } if message.contains("reported finished")), "{got:?}");
    assert_eq!(step_ids(&got), vec![id("r1", "rail", 1)]);
    assert_eq!(got.len(), 3, "{got:?}");
    watcher.stop();
}

#[test]
fn new_run_directory_after_start_is_picked_up() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    // Written in place right after mkdir: maybe before notify watches
    // the new directories, so only the scan of the new run finds it.
    write(&root.join("r9/beam/step-0.obj"), b"zero");
    publish(&root.join("r9/beam/step-1.obj"), b"one");
    write(&root.join("r9/door/step-0.ply"), b"door");
    let (got, ok) = until(&rx, |got| steps(got).len() >= 3);
    assert!(ok, "{got:?}");
    let mut ids = step_ids(&got);
    ids.sort();
    assert_eq!(ids, vec![id("r9", "beam", 0), id("r9", "beam", 1), id("r9", "door", 0)]);
    assert!(steps(&during(&rx, DEBOUNCE * 4)).is_empty(), "each once");
    watcher.stop();
}

#[test]
fn file_without_a_step_number_is_one_problem_and_watching_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    std::fs::create_dir_all(root.join("r1/rail")).unwrap();
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let rest = root.join("r1/rail/rest.obj");
    write(&rest, b"no number");
    let (got, ok) = until(&rx, |got| !problems(got).is_empty());
    assert!(ok, "{got:?}");
    assert_eq!(problems(&got), vec![(rest.as_path(), "no step number in the file name: not a timestep")]);
    // Touched again: no second line.
    std::fs::OpenOptions::new().append(true).open(&rest).unwrap().write_all(b"x").unwrap();
    publish(&root.join("r1/rail/step-1.obj"), b"one");
    let (got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    assert!(problems(&got).is_empty(), "{got:?}");
    assert_eq!(step_ids(&got), vec![id("r1", "rail", 1)]);
    watcher.stop();
}

#[test]
fn files_outside_the_layout_are_problems_once() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    write(&root.join("stray.obj"), b"x");
    write(&root.join("r1/log.txt"), b"x");
    write(&root.join("r1/rail/notes.txt"), b"x");
    write(&root.join("r1/rail/sub/step-1.obj"), b"x");
    write(&root.join("r1/rail/sub/step-2.obj"), b"x");
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let (got, ok) = until(&rx, |got| problems(got).len() >= 4);
    assert!(ok, "{got:?}");
    let mut paths: Vec<_> = problems(&got).iter().map(|(p, _)| p.to_path_buf()).collect();
    paths.sort();
    let want = ["r1/log.txt", "r1/rail/notes.txt", "r1/rail/sub", "stray.obj"].map(|p| root.join(p));
    assert_eq!(paths, want);
    assert!(during(&rx, DEBOUNCE * 4).is_empty());
    watcher.stop();
}

#[test]
fn stop_returns_promptly_and_disconnects_even_with_a_full_channel() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().canonicalize().unwrap();
    for step in 0..5 {
        write(&root.join(format!("r1/rail/step-{step}.obj")), b"mesh");
    }
    std::thread::sleep(DEBOUNCE * 2);
    let (tx, rx) = channel::bounded(1);
    let watcher =
        Watcher::start(options(&root, Completion::Rename, never()), nothing_seen(), nothing_failed(), tx).unwrap();
    // Nobody reads: the watcher thread blocks on the second step.
    let deadline = Instant::now() + PATIENCE;
    while rx.is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(DEBOUNCE);
    assert_eq!(rx.len(), 1);
    let t = Instant::now();
    watcher.stop();
    assert!(t.elapsed() < Duration::from_secs(1), "stop took {:?}", t.elapsed());
    assert!(matches!(rx.recv_timeout(PATIENCE), Ok(WatchEvent::Step(_))));
    assert_eq!(rx.recv_timeout(PATIENCE), Err(channel::RecvTimeoutError::Disconnected));
}

#[test]
fn watcher_can_move_to_another_thread() {
    fn send<T: Send>() {}
    send::<Watcher>();
    send::<WatchEvent>();
}

#[test]
fn missing_root_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-campaign");
    let opts = options(&missing, Completion::Rename, never());
    let (tx, _rx) = channel::bounded(1);
    let err = Watcher::start(opts, nothing_seen(), nothing_failed(), tx).err().expect("a missing root fails");
    assert!(matches!(&err, WatchError::Root { root, .. } if *root == missing), "{err:?}");
    assert!(err.to_string().contains("no-such-campaign"), "{err}");
}

#[test]
fn two_roots_with_the_same_run_name_are_a_recorded_failure_not_a_silent_drop() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    write(&a.join("r1/rail/step-1.obj"), b"one");
    write(&b.join("r1/rail/step-1.obj"), b"other one");
    write(&b.join("r2/rail/step-1.obj"), b"own run");
    let (a, b) = (a.canonicalize().unwrap(), b.canonicalize().unwrap());
    std::thread::sleep(DEBOUNCE * 2);
    let opts = WatchOptions { roots: vec![b.clone(), a.clone()], ..options(&a, Completion::Rename, never()) };
    let (watcher, rx) = start(opts, nothing_seen());
    let (mut got, ok) = until(&rx, |got| steps(got).len() >= 2);
    assert!(ok, "{got:?}");
    // Later steps of the refused run: still refused, and no second line.
    publish(&b.join("r1/rail/step-2.obj"), b"two");
    got.extend(during(&rx, DEBOUNCE * 6));
    let mut ids: Vec<_> = steps(&got).iter().map(|s| (s.root.clone(), s.run.clone())).collect();
    ids.sort();
    assert_eq!(ids, vec![(a.clone(), "r1".to_string()), (b.clone(), "r2".to_string())], "{got:?}");
    let refused: Vec<_> = got
        .iter()
        .filter_map(|e| if let WatchEvent::Refused { path, message } = e { Some((path, message)) } else { None })
        .collect();
    assert_eq!(refused.len(), 1, "{got:?}");
    assert_eq!(refused[0].0, &b.join("r1"));
    let message = refused[0].1;
    assert!(message.contains(&*a.to_string_lossy()) && message.contains(&*b.to_string_lossy()), "{message}");
    watcher.stop();
}

#[cfg(unix)]
#[test]
fn a_symlink_leaving_the_root_is_not_followed() {
    use std::os::unix::fs::symlink;
    let dir = tempfile::tempdir().unwrap();
    let (root, outside) = (dir.path().join("root"), dir.path().join("outside"));
    write(&outside.join("passwd"), b"root:x:0:0:secret:/root:/bin/sh\n");
    write(&root.join("r1/rail/step-1.obj"), b"one");
    symlink(outside.join("passwd"), root.join("r1/rail/step-98.obj")).unwrap();
    // A link that stays inside the root is followed.
    symlink(root.join("r1/rail/step-1.obj"), root.join("r1/rail/step-2.obj")).unwrap();
    let root = root.canonicalize().unwrap();
    std::thread::sleep(DEBOUNCE * 2);
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let (mut got, ok) = until(&rx, |got| steps(got).len() >= 2);
    assert!(ok, "{got:?}");
    // Made while watching: also not followed.
    symlink(outside.join("passwd"), root.join("r1/rail/step-99.obj")).unwrap();
    got.extend(during(&rx, DEBOUNCE * 6));
    assert_eq!(step_ids(&got), vec![id("r1", "rail", 1), id("r1", "rail", 2)], "{got:?}");
    let mut p = problems(&got);
    p.sort();
    let (l98, l99) = (root.join("r1/rail/step-98.obj"), root.join("r1/rail/step-99.obj"));
    assert_eq!(p, vec![(l98.as_path(), LINK_LEAVES_ROOT), (l99.as_path(), LINK_LEAVES_ROOT)], "{got:?}");
    watcher.stop();
}

#[cfg(unix)]
#[test]
fn a_symlinked_run_directory_outside_the_root_is_not_ingested() {
    use std::os::unix::fs::symlink;
    let dir = tempfile::tempdir().unwrap();
    let (root, outside) = (dir.path().join("root"), dir.path().join("outside"));
    write(&outside.join("run/rail/step-1.obj"), b"elsewhere");
    write(&outside.join("d3/d3plot"), b"family");
    write(&root.join("r1/rail/step-1.obj"), b"one");
    std::fs::create_dir_all(root.join("r2")).unwrap();
    symlink(outside.join("run"), root.join("r9")).unwrap();
    symlink(outside.join("d3"), root.join("r8")).unwrap();
    // A component linked elsewhere inside a real run.
    symlink(outside.join("run/rail"), root.join("r2/rail")).unwrap();
    let root = root.canonicalize().unwrap();
    std::thread::sleep(DEBOUNCE * 2);
    let (watcher, rx) = start(options(&root, Completion::Rename, never()), nothing_seen());
    let (mut got, ok) = until(&rx, |got| !steps(got).is_empty());
    assert!(ok, "{got:?}");
    // Written through the link while watching: not followed either.
    write(&outside.join("run/rail/step-2.obj"), b"later");
    got.extend(during(&rx, DEBOUNCE * 6));
    assert_eq!(step_ids(&got), vec![id("r1", "rail", 1)], "{got:?}");
    assert!(!got.iter().any(|e| matches!(e, WatchEvent::Family { .. })), "{got:?}");
    let mut p = problems(&got);
    p.sort();
    let want = [root.join("r2/rail"), root.join("r8"), root.join("r9")];
    assert_eq!(p, want.iter().map(|p| (p.as_path(), LINK_LEAVES_ROOT)).collect::<Vec<_>>(), "{got:?}");
    watcher.stop();
}
