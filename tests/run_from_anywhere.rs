//! The binary run as a new user runs it: from a directory that is not the
//! checkout's root, so `models/…`, `config/default.toml` and
//! `../shared/…` are not there (issue "It only works from the repository
//! root").

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn cosma(dir: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cosma"));
    c.current_dir(dir).env_remove("COSMA_GALLOP_DIR").env_remove("COSMA_TOKEN");
    c
}

fn run(c: &mut Command) -> Output {
    c.output().expect("cosma runs")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// A small generated crash campaign in `dir/campaign`.
fn small_campaign(dir: &Path) {
    let out = run(cosma(dir)
        .args(["example", "crash", "--runs", "4", "--steps", "4", "--vertices", "800"])
        .args(["--out", "campaign"]));
    assert!(out.status.success(), "example crash: {}", text(&out.stderr));
}

#[test]
fn analyze_uses_the_built_in_model_from_another_directory() {
    let dir = tempfile::tempdir().unwrap();
    small_campaign(dir.path());
    let out = run(cosma(dir.path()).args(["analyze", "campaign", "--base-faces", "40", "--out", "results"]));
    assert!(out.status.success(), "analyze: {}", text(&out.stderr));
    assert!(std::fs::read_dir(dir.path().join("results")).unwrap().next().is_some(), "nothing written");
    assert!(!dir.path().join("analysis").exists());
}

#[test]
fn a_missing_model_suggests_model_flag() {
    let dir = tempfile::tempdir().unwrap();
    small_campaign(dir.path());
    let out =
        run(cosma(dir.path()).args(["analyze", "campaign", "--model", "no/such.safetensors", "--out", "results"]));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("no/such.safetensors does not exist"), "{err}");
    assert!(err.contains("--model"), "{err}");
    assert!(!err.contains("such.json"), "blames the sidecar: {err}");
    assert!(!dir.path().join("results").exists(), "wrote before checking the model");
}

#[test]
fn interpolate_uses_the_built_in_model_from_another_directory() {
    // The default --model is found even without the meshes: the error is
    // about the missing mesh, not about models/gallop-r4.json.
    let dir = tempfile::tempdir().unwrap();
    let out = run(cosma(dir.path()).args(["interpolate", "a.obj", "b.obj", "--base", "base.obj", "--out", "x.obj"]));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(!err.contains("gallop-r4"), "{err}");
    assert!(err.contains("a.obj"), "{err}");
}

#[test]
fn demo_basics_runs_from_another_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(cosma(dir.path()).args(["demo", "--basics", "--level", "2", "--out", "demo"]));
    assert!(out.status.success(), "demo --basics: {}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(!stdout.contains("no model at"), "{stdout}");
    assert!(dir.path().join("demo/analysis").is_dir());
}

#[test]
fn gallop_dir_env_is_honoured_by_the_commands() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("my-gallop");
    let out = run(cosma(dir.path()).env("COSMA_GALLOP_DIR", &data).args(["bench", "patches"]));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains(&data.join("runs").display().to_string()), "{err}");
    assert!(!err.contains("../shared"), "{err}");
}

#[test]
fn serve_without_config_uses_the_built_in_default() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = cosma(dir.path())
        .arg("serve")
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut seen = Vec::new();
    let mut configured = false;
    while Instant::now() < deadline {
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(line) => {
                configured |= line.contains("configuration: the built-in default configuration");
                let watching = line.contains("watching");
                seen.push(line);
                if watching {
                    break;
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                if child.try_wait().unwrap().is_some() {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    let log = seen.join("\n");
    assert!(configured, "{log}");
    assert!(!log.contains("config/default.toml: No such file"), "{log}");
    assert!(!log.contains("model.path: models/crash-r4.safetensors does not exist"), "{log}");
}

/// A one-shot HTTP server answering any request with `body`.
fn serve_once(body: String) -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        if let Ok((mut s, _)) = listener.accept() {
            let mut buf = [0u8; 4096];
            let _ = s.read(&mut buf);
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: text/plain\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let _ = s.write_all(head.as_bytes());
            let _ = s.write_all(body.as_bytes());
        }
    });
    url
}

#[test]
fn query_into_a_closed_pipe_exits_quietly() {
    let dir = tempfile::tempdir().unwrap();
    let url = serve_once("cosma_metric 1\n".repeat(20_000));
    let mut child = cosma(dir.path())
        .args(["query", "--url", &url, "metrics"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -c1`: the reader goes away before cosma has printed.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = text(&out.stderr);
    assert!(!err.contains("panicked") && !err.contains("Broken pipe"), "{err}");
    use std::os::unix::process::ExitStatusExt;
    assert!(out.status.success() || out.status.signal() == Some(libc::SIGPIPE), "{:?}: {err}", out.status);
}

#[test]
fn bench_ingest_checks_the_model_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let out = run(cosma(dir.path()).args(["bench", "ingest", "--model", "no/such.safetensors", "--dir", "bench"]));
    assert!(!out.status.success());
    let err = text(&out.stderr);
    assert!(err.contains("no/such.safetensors does not exist") && err.contains("--model"), "{err}");
    assert!(!dir.path().join("bench").exists(), "wrote before checking the model");
}

#[test]
fn serve_with_a_missing_explicit_model_path_names_the_key() {
    // A path the user chose that names no file: serving the built-in model
    // instead would be serving another model than configured.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("cosma.toml"),
        "[watch]\nroots = [\"runs\"]\n[model]\npath = \"my/model.safetensors\"\n[store]\npath = \"store\"\n\
         [http]\naddress = \"127.0.0.1:0\"\n",
    )
    .unwrap();
    let mut child = cosma(dir.path())
        .args(["serve", "--config", "cosma.toml"])
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("cosma serve is still running on a missing model");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(!status.success(), "{err}");
    assert!(err.contains("model.path: my/model.safetensors does not exist"), "{err}");
    assert!(err.contains(&dir.path().display().to_string()), "the relative path's directory: {err}");
    assert!(!dir.path().join("store").exists(), "the store was created before the model was checked");
    assert!(!dir.path().join("runs").exists(), "the root was created before the model was checked");
}

#[test]
fn validate_outside_the_checkout_says_the_built_in_model_serves() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cosma.toml"), "[runs]\nmarker = \"FINISHED\"\n").unwrap();
    let out = run(cosma(dir.path()).args(["validate", "cosma.toml"]));
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(!stdout.contains("warning: model.path"), "{stdout}");
    assert!(
        stdout.contains("Encodes with the model built into cosma (models/crash-r4.safetensors; no such file here)"),
        "{stdout}"
    );

    // A path of the user's that names no file: a warning that serve
    // refuses it, and the summary says so too.
    std::fs::write(dir.path().join("mine.toml"), "[model]\npath = \"my/model.safetensors\"\n").unwrap();
    let out = run(cosma(dir.path()).args(["validate", "mine.toml"]));
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        stdout.contains("warning: model.path: my/model.safetensors does not exist")
            && stdout.contains("`cosma serve` refuses to start without it"),
        "{stdout}"
    );
    assert!(stdout.contains("Encodes with my/model.safetensors (missing: cosma serve refuses to start)"), "{stdout}");
}
