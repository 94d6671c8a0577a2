//! The shipped configuration files (`config/`, `deploy/`) validate, so a
//! broken one fails CI, and `cosma validate` accepts them and rejects an
//! unknown key by name.

use cosma::config::Config;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            toml_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "toml") {
            out.push(path);
        }
    }
}

fn cosma(args: &[&str]) -> Output {
    // Paths in a configuration are relative to the current directory: run
    // where the shipped files expect to be run.
    Command::new(env!("CARGO_BIN_EXE_cosma")).args(args).current_dir(root()).output().expect("cosma runs")
}

#[test]
fn every_shipped_config_validates() {
    let mut files = Vec::new();
    toml_files(&root().join("config"), &mut files);
    assert!(files.iter().any(|f| f.ends_with("config/default.toml")), "{files:?}");
    for f in &files {
        if let Err(e) = Config::load(f) {
            panic!("{e}");
        }
    }
}

#[test]
fn deploy_configs_validate() {
    // The unit's and the image's files name absolute paths that need not
    // exist here: the missing model file is a warning, not an error.
    let mut files = Vec::new();
    toml_files(&root().join("deploy"), &mut files);
    assert!(files.iter().any(|f| f.ends_with("deploy/cosma.toml")), "{files:?}");
    assert!(files.iter().any(|f| f.ends_with("deploy/container.toml")), "{files:?}");
    for f in &files {
        if let Err(e) = Config::load(f) {
            panic!("{e}");
        }
    }
}

#[test]
fn shipped_default_is_the_built_in_default() {
    let loaded = Config::load(root().join("config/default.toml")).unwrap();
    let mut default = Config::default();
    // The model-file warning depends on the current directory, which is the
    // same here for both; compare everything else exactly.
    default.warnings.clone_from(&loaded.warnings);
    assert_eq!(loaded, default);
}

#[test]
fn validate_accepts_the_default() {
    let out = cosma(&["validate", "config/default.toml"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.starts_with("config/default.toml: ok\n"), "{stdout}");
    assert!(stdout.contains("Watches ./runs for <root>/<run>/<component>/<step>.{obj,ply,vtk}"), "{stdout}");
    assert!(stdout.contains("<root>/<run>/DONE"), "{stdout}");

    let out = cosma(&["validate", "config/default.toml", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["remesh"]["level"], 4);
    assert_eq!(json["http"]["address"], "127.0.0.1:8080");
    assert_eq!(json["webhooks"], serde_json::json!([]));
}

#[test]
fn validate_rejects_an_unknown_key_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("typo.toml");
    std::fs::write(&path, "[remesh]\nlevel = 3\nbase_facse = 80\n").unwrap();
    let out = cosma(&["validate", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted: {}", String::from_utf8_lossy(&out.stdout));
    assert!(stderr.contains("base_facse"), "{stderr}");
    assert!(stderr.contains(&format!("{}:3:1", path.display())), "{stderr}");
}

#[test]
fn validate_lists_every_problem() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.toml");
    std::fs::write(&path, "[remesh]\nlevel = 7\n[analysis]\nwindow = 0\n").unwrap();
    let out = cosma(&["validate", path.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(stderr.contains("remesh.level: 7 is out of range (1 to 5)"), "{stderr}");
    assert!(stderr.contains("analysis.window: 0 must be in (0, 1]"), "{stderr}");
}
