//! `cosma remesh` and `cosma transfer`: remesh a solver mesh once, carry its
//! timesteps over with the saved map.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::Serialize;

use cosma::config::{check_remesh, RemeshNames};
use cosma::mesh::io;
use cosma::mesh::repair::RepairReport;
use cosma::semireg::{remesh as remesh_mesh, FitQuality, RemeshOptions, TransferMap};

/// File names inside a remesh directory.
pub const BASE_FILE: &str = "base.obj";
/// The fitted semi-regular mesh.
pub const SEMIREG_FILE: &str = "semireg.obj";
/// The transfer map.
pub const MAP_FILE: &str = "transfer.map";
/// The JSON report.
pub const REPORT_FILE: &str = "remesh.json";
/// Fold sites printed (all of them are in the report).
const FOLD_SITES_SHOWN: usize = 5;

#[derive(Debug, Serialize)]
struct Report<'a> {
    input: String,
    input_vertices: usize,
    input_faces: usize,
    level: u32,
    base_faces_asked: usize,
    base_faces: usize,
    base_vertices: usize,
    semireg_vertices: usize,
    semireg_faces: usize,
    seconds: f64,
    repair: &'a RepairReport,
    quality: &'a FitQuality,
    warnings: &'a [String],
}

/// The input, options and output directory of `cosma remesh`.
#[derive(Debug, clap::Args)]
pub struct RemeshArgs {
    /// Input mesh (.obj, .ply or .vtk).
    pub input: PathBuf,
    /// Refinement level of the semi-regular mesh.
    #[arg(long, default_value_t = 4)]
    pub level: u32,
    /// Base faces (patches) asked for.
    #[arg(long, default_value_t = 120)]
    pub base_faces: usize,
    /// Dihedral angle (degrees) above which an edge is a crease to keep;
    /// 180 keeps only boundaries.
    #[arg(long, default_value_t = 80.0)]
    pub crease_angle: f64,
    /// Relaxation steps per level.
    #[arg(long, default_value_t = 8)]
    pub iterations: u32,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the JSON report instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Remeshes `args.input` into `args.out` with the flags' options.
pub fn run(args: &RemeshArgs) -> Result<()> {
    let opts = options(args.level, args.base_faces, args.crease_angle, args.iterations)?;
    remesh(&args.input, &opts, &args.out, args.json)
}

/// The remesh directory and timestep `cosma transfer` carries over.
#[derive(Debug, clap::Args)]
pub struct TransferArgs {
    /// Directory written by `cosma remesh`.
    pub dir: PathBuf,
    /// The timestep (same connectivity as the remeshed input).
    pub step: PathBuf,
    /// Output semi-regular mesh.
    #[arg(short, long)]
    pub out: PathBuf,
}

/// Carries `args.step` over with the map in `args.dir`.
pub fn run_transfer(args: &TransferArgs) -> Result<()> {
    transfer(&args.dir, &args.step, &args.out)
}

/// The remesh options from `cosma remesh`'s flags, checked by the same
/// function as the configuration's `[remesh]` ([`check_remesh`]):
/// `--crease-angle` in (0, 180] (180 keeps only boundaries), `--level` 1
/// to 5, `--base-faces` at least 4. The error lists every bad flag.
pub fn options(level: u32, base_faces: usize, crease_angle: f64, iterations: u32) -> Result<RemeshOptions> {
    check_flags(level, base_faces, crease_angle)?;
    let crease_angle_deg = (crease_angle < 180.0).then_some(crease_angle);
    Ok(RemeshOptions { level, base_faces, crease_angle_deg, iterations })
}

fn check_flags(level: u32, base_faces: usize, crease_angle: f64) -> Result<()> {
    let problems = check_remesh(level, base_faces, crease_angle, RemeshNames::FLAGS);
    if problems.is_empty() {
        return Ok(());
    }
    let lines: Vec<String> = problems.iter().map(|p| p.to_string()).collect();
    bail!("{}", lines.join("\n"))
}

/// `cosma remesh IN --level L --base-faces N --out DIR`. The options are
/// checked like the flags (see [`options`]).
pub fn remesh(input: &Path, opts: &RemeshOptions, out: &Path, json: bool) -> Result<()> {
    // The same options back, checked (no crease angle is 180).
    let opts = &options(opts.level, opts.base_faces, opts.crease_angle_deg.unwrap_or(180.0), opts.iterations)?;
    let mesh = io::read_mesh(input)?;
    let start = Instant::now();
    let r = remesh_mesh(&mesh, opts).with_context(|| format!("remeshing {}", input.display()))?;
    let seconds = start.elapsed().as_secs_f64();
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    io::write_mesh(out.join(BASE_FILE), &r.base, None)?;
    io::write_mesh(out.join(SEMIREG_FILE), &r.mesh, None)?;
    let map_path = out.join(MAP_FILE);
    std::fs::write(&map_path, r.map.to_bytes()).with_context(|| format!("writing {}", map_path.display()))?;
    let report = Report {
        input: input.display().to_string(),
        input_vertices: mesh.positions.len(),
        input_faces: mesh.faces.len(),
        level: opts.level,
        base_faces_asked: opts.base_faces,
        base_faces: r.base.faces.len(),
        base_vertices: r.base.positions.len(),
        semireg_vertices: r.mesh.positions.len(),
        semireg_faces: r.mesh.faces.len(),
        seconds,
        repair: &r.repair,
        quality: &r.quality,
        warnings: &r.warnings,
    };
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join(REPORT_FILE), &text).with_context(|| format!("writing {}", out.display()))?;
    if json {
        println!("{text}");
        return Ok(());
    }
    let q = &r.quality;
    println!(
        "{}: {} vertices, {} faces -> base {} faces ({} asked), level {}: {} vertices, {} faces in {:.2} s",
        input.display(),
        mesh.positions.len(),
        mesh.faces.len(),
        r.base.faces.len(),
        opts.base_faces,
        opts.level,
        r.mesh.positions.len(),
        r.mesh.faces.len(),
        seconds
    );
    for line in r.repair.lines() {
        println!("  repaired: {line}");
    }
    println!("  P2S semi-regular vertices -> input:      mean {:.3e}  max {:.3e}", q.forward.mean, q.forward.max);
    println!(
        "  P2S semi-regular face centres -> input:  mean {:.3e}  max {:.3e}",
        q.face_centres.mean, q.face_centres.max
    );
    println!("  P2S input vertices -> semi-regular:      mean {:.3e}  max {:.3e}", q.reverse.mean, q.reverse.max);
    println!("  Hausdorff (vertex-sampled):              {:.3e}", q.hausdorff);
    println!(
        "  angles: semi-regular {:.1}..{:.1} deg ({} faces under {} deg), base {:.1}..{:.1} deg; flipped faces {} ({} at their corners)",
        q.angles_deg[0],
        q.angles_deg[1],
        q.sliver_faces,
        cosma::semireg::SLIVER_DEG,
        q.base_angles_deg[0],
        q.base_angles_deg[1],
        q.flipped_faces,
        q.flipped_at_corners
    );
    for site in q.fold_sites.iter().take(FOLD_SITES_SHOWN) {
        println!("  folds: {}", site.describe());
    }
    if q.fold_sites.len() > FOLD_SITES_SHOWN {
        println!("  folds: {} more site(s) in {}", q.fold_sites.len() - FOLD_SITES_SHOWN, REPORT_FILE);
    }
    for w in &r.warnings {
        println!("  warning: {w}");
    }
    println!("  wrote {}, {}, {}, {} in {}", BASE_FILE, SEMIREG_FILE, MAP_FILE, REPORT_FILE, out.display());
    Ok(())
}

/// Reads the transfer map of a remesh directory.
pub fn read_map(dir: &Path) -> Result<TransferMap> {
    let path = dir.join(MAP_FILE);
    let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    TransferMap::from_bytes(&bytes).with_context(|| format!("reading {}", path.display()))
}

/// `cosma transfer DIR STEP -o OUT`.
pub fn transfer(dir: &Path, step: &Path, out: &Path) -> Result<()> {
    let map = read_map(dir)?;
    let mesh = io::read_mesh(step)?;
    let start = Instant::now();
    let sr = map
        .apply(&mesh)
        .with_context(|| format!("{} does not match the remeshed input of {}", step.display(), dir.display()))?;
    let us = start.elapsed().as_secs_f64() * 1e6;
    io::write_mesh(out, &sr, None)?;
    println!("{} -> {}: {} semi-regular vertices in {:.0} us", step.display(), out.display(), sr.positions.len(), us);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remesh_flags_are_checked_like_the_config() {
        assert!(options(4, 120, 80.0, 8).is_ok());
        assert_eq!(options(4, 120, 180.0, 8).unwrap().crease_angle_deg, None);
        for (angle, shown) in [(f64::NAN, "NaN"), (-5.0, "-5"), (0.0, "0"), (200.0, "200")] {
            let e = options(4, 120, angle, 8).unwrap_err().to_string();
            assert_eq!(e, format!("--crease-angle: {shown} must be in (0, 180]"));
        }
        let e = options(9, 2, 80.0, 8).unwrap_err().to_string();
        assert_eq!(e, "--level: 9 is out of range (1 to 5)\n--base-faces: 2 must be at least 4");
        // Options built elsewhere (a NaN or negative angle passed through
        // as Some) are refused before anything is read or written.
        let dir = tempfile::tempdir().unwrap();
        let opts = RemeshOptions { crease_angle_deg: Some(-1.0), ..Default::default() };
        let e = remesh(&dir.path().join("none.obj"), &opts, &dir.path().join("out"), false).unwrap_err();
        assert_eq!(e.to_string(), "--crease-angle: -1 must be in (0, 180]");
        assert!(!dir.path().join("out").exists());
    }
}
