//! `cosma inspect` of an LS-DYNA d3plot family: what the model holds
//! (nodes, shells and the triangles among them, other elements, parts),
//! its states and times, and which components cosma makes of it.

use anyhow::{Context, Result};
use cosma::mesh::io::d3plot::{D3plot, Deletion};
use cosma::source::parts::{components, PartInfo, PartSelection, ShellRef};
use serde::Serialize;
use std::path::Path;

/// A part in the report.
#[derive(Debug, Serialize)]
struct PartRow {
    id: i64,
    title: Option<String>,
    shells: usize,
    /// The component it becomes (with the default selection), or why not.
    component: Option<String>,
    skipped: Option<String>,
}

/// What `cosma inspect` reports about a d3plot family.
#[derive(Debug, Serialize)]
struct FamilyReport {
    path: String,
    members: Vec<String>,
    title: String,
    release: String,
    word_size: usize,
    little_endian: bool,
    nodes: usize,
    shells: usize,
    shells_triangular: usize,
    solids: usize,
    thick_shells: usize,
    beams: usize,
    parts: Vec<PartRow>,
    state_carries: Vec<&'static str>,
    state_bytes: u64,
    states: usize,
    times: Vec<f64>,
    ended: bool,
}

/// Whether `path` is a d3plot file: a family member's name (`d3plot`,
/// `d3plot01`, …), another name starting with `d3plot` (`d3plot.fz`), or
/// FEMZIP-compressed content, so that the reader's error names what it is.
pub(super) fn is_d3plot(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    if name.starts_with(cosma::source::FAMILY_BASE) {
        return true;
    }
    // Only a regular file is opened to look: opening a FIFO waits for a
    // writer, and the mesh reader refuses anything else with a clear error.
    if !std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        return false;
    }
    let mut head = [0u8; 512];
    let n = std::fs::File::open(path).and_then(|mut f| std::io::Read::read(&mut f, &mut head)).unwrap_or(0);
    cosma::mesh::io::d3plot::is_femzip(&head[..n])
}

/// Prints the report of the family whose member `path` is.
pub(super) fn inspect(path: &Path, json: bool, base_faces: usize) -> Result<()> {
    // A member stands for its family; any other d3plot file for itself.
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let first = match cosma::source::family_member(name) {
        Some(_) => path.with_file_name(cosma::source::FAMILY_BASE),
        None => path.to_path_buf(),
    };
    let mut family =
        D3plot::open(&first).with_context(|| format!("reading the d3plot family of {}", path.display()))?;
    family.refresh()?;
    let model = family.model();
    let c = &model.control;
    let selection = PartSelection { min_triangles: base_faces, ..PartSelection::default() };
    let parts: Vec<PartInfo> = model.parts.iter().map(|p| PartInfo { id: p.id, title: p.title.clone() }).collect();
    let shells: Vec<ShellRef> = model.shells.iter().map(|s| ShellRef { nodes: s.nodes, part: s.part }).collect();
    let made = components(&parts, &shells, &model.coordinates, &selection)?;
    let mut shells_of = vec![0usize; model.parts.len()];
    for s in &model.shells {
        if let Some(n) = shells_of.get_mut(s.part as usize) {
            *n += 1;
        }
    }
    let mut rows: Vec<PartRow> = model
        .parts
        .iter()
        .enumerate()
        .map(|(i, p)| PartRow {
            id: p.id,
            title: p.title.clone(),
            shells: shells_of[i],
            component: made.components.iter().find(|c| c.part_ids.contains(&p.id)).map(|c| c.name.clone()),
            skipped: made.skipped.iter().find(|s| s.part_ids.contains(&p.id)).map(|s| s.reason.clone()),
        })
        .collect();
    rows.sort_by_key(|r| r.id);
    let mut carries = Vec::new();
    for (on, what) in [
        (c.has_coordinates, "coordinates"),
        (c.has_temperatures, "temperatures"),
        (c.has_velocities, "velocities"),
        (c.has_accelerations, "accelerations"),
        (c.deletion == Deletion::Nodes, "node deletion flags"),
        (c.deletion == Deletion::Elements, "element deletion flags"),
    ] {
        if on {
            carries.push(what);
        }
    }
    let members =
        cosma::mesh::io::d3plot::family_members(first.parent().unwrap_or(Path::new(".")), cosma::source::FAMILY_BASE)
            .with_context(|| format!("listing the family of {}", first.display()))?;
    let report = FamilyReport {
        path: first.display().to_string(),
        members: members.iter().filter_map(|m| m.file_name().map(|n| n.to_string_lossy().into_owned())).collect(),
        title: c.title.clone(),
        release: c.release.clone(),
        word_size: c.word_size,
        little_endian: c.little_endian,
        nodes: c.nodes,
        shells: model.shells.len(),
        shells_triangular: model.triangle_count(),
        solids: model.solids,
        thick_shells: model.thick_shells,
        beams: model.beams,
        parts: rows,
        state_carries: carries,
        state_bytes: c.state_bytes(),
        states: family.states().len(),
        times: family.states().iter().map(|s| s.time).collect(),
        ended: family.ended(),
    };
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    let r = &report;
    println!("{} (d3plot family: {})", r.path, r.members.join(", "));
    println!(
        "  title {:?}, {}-byte words, {} endian",
        r.title,
        r.word_size,
        if r.little_endian { "little" } else { "big" }
    );
    println!(
        "  nodes {}, shells {} ({} triangles), solids {}, thick shells {}, beams {}",
        r.nodes, r.shells, r.shells_triangular, r.solids, r.thick_shells, r.beams
    );
    println!("  parts {}:", r.parts.len());
    for p in &r.parts {
        let becomes = match (&p.component, &p.skipped) {
            (Some(c), _) => format!("component {c}"),
            (None, Some(why)) => format!("skipped: {why}"),
            (None, None) => "no shells".into(),
        };
        println!("    {:>10}  {:<30} {:>7} shells  {becomes}", p.id, p.title.as_deref().unwrap_or("-"), p.shells);
    }
    println!("  states {} ({} bytes each; carry {})", r.states, r.state_bytes, r.state_carries.join(", "));
    if let (Some(first), Some(last)) = (r.times.first(), r.times.last()) {
        println!("  times {first} .. {last}");
    }
    println!("  {}", if r.ended { "ended (end mark)" } else { "no end mark yet (the solver may still be writing)" });
    Ok(())
}
