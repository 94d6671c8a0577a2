//! `cosma serve` as a process: killed with SIGKILL in the middle of
//! ingesting, then restarted on the same store, it ends up with every
//! timestep stored once, and a SIGTERM stops it cleanly with a summary.

use cosma::example::crash::{Campaign, CampaignSpec};
use cosma::mesh::io::write_mesh;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const RUNS: usize = 3;
const STEPS: usize = 8;

fn start(config: &Path) -> (Child, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cosma"))
        .args(["serve", "--config"])
        .arg(config)
        .env("RUST_LOG", "info")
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
    wait_lines(&rx, "run finished", RUNS - 1, &mut log);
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
