//! The solver-output readers must never panic: random bytes, mutated
//! headers and cut files of d3plot families and legacy VTK end in `Ok` or
//! an error naming the input. Also checks that cosma's own VTK output reads
//! back as the mesh it wrote.

use cosma::mesh::io::d3plot::write::{encode_header_and_geometry, encode_state, PartOut, ShellModel, ShellOut};
use cosma::mesh::io::d3plot::write::{StateOut, WriteOptions};
use cosma::mesh::io::d3plot::{list_states, parse_model};
use cosma::mesh::io::vtk_read::parse_vtk;
use cosma::mesh::io::{read_mesh, write_mesh, Scalars};
use cosma::mesh::TriMesh;
use proptest::prelude::*;
use proptest::sample::Index;

#[path = "common/fuzz.rs"]
#[macro_use]
mod fuzz;

/// A two-part shell model of 3 x 3 quads (16 nodes) and a triangle.
fn model() -> ShellModel {
    let mut m = ShellModel { title: "fuzz".into(), ..ShellModel::default() };
    for j in 0..4 {
        for i in 0..4 {
            m.coordinates.push([i as f64, j as f64, 0.0]);
        }
    }
    m.coordinates.push([5.0, 0.0, 0.0]);
    m.node_ids = (1..=17).collect();
    for j in 0..3u32 {
        for i in 0..3u32 {
            let a = 4 * j + i;
            m.shells.push(ShellOut { id: m.shells.len() as i64 + 1, nodes: [a, a + 1, a + 5, a + 4], part: 0 });
        }
    }
    m.shells.push(ShellOut { id: 100, nodes: [3, 16, 7, 7], part: 1 });
    m.parts = vec![PartOut { id: 10, title: "plate".into() }, PartOut { id: 20, title: "tab".into() }];
    m
}

/// `d3plot` with the geometry and two states behind it, as one buffer.
fn family() -> (Vec<u8>, usize) {
    let m = model();
    let opts = WriteOptions { states_in_first_member: true, block_padding: false, ..WriteOptions::default() };
    let mut bytes = encode_header_and_geometry(&m, &opts).unwrap();
    let geometry = bytes.len();
    for t in 0..2 {
        let c: Vec<[f64; 3]> = m.coordinates.iter().map(|p| [p[0], p[1], t as f64 * 0.1]).collect();
        let state = StateOut { time: t as f64, coordinates: &c, velocities: None, deleted: None };
        bytes.extend(encode_state(&m, &opts, &state).unwrap());
    }
    (bytes, geometry)
}

/// Parses `bytes` as a first member and lists its states; a panic fails
/// the test by itself, an error must name the origin.
fn check_d3plot(bytes: &[u8]) {
    match parse_model(bytes, "fuzz/d3plot") {
        Ok(model) => {
            if let Err(e) = list_states(&model, &[bytes], "fuzz/d3plot") {
                assert!(e.to_string().contains("fuzz/d3plot"), "{e}");
            }
        }
        Err(e) => assert!(e.to_string().contains("fuzz/d3plot"), "{e}"),
    }
}

fn check_vtk(bytes: &[u8]) {
    if let Err(e) = parse_vtk(bytes, "fuzz.vtk") {
        let text = e.to_string();
        assert!(text.starts_with("fuzz.vtk"), "{text}");
        assert!(text.len() < 400, "a message quotes too much of the file: {text}");
    }
}

const VTK: &str = "# vtk DataFile Version 3.0\nvtk output\nASCII\nDATASET UNSTRUCTURED_GRID\nFIELD FieldData 1\n\
                   TIME 1 1 double\n0.5\nPOINTS 5 float\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\nCELLS 2 9\n4 0 1 2 3\n\
                   3 1 4 2\nCELL_TYPES 2\n9\n5\nCELL_DATA 2\nSCALARS PART_ID int 1\nLOOKUP_TABLE default\n1\n2\n";

#[test]
fn the_generated_family_reads_back() {
    let (bytes, _) = family();
    let model = parse_model(&bytes, "fuzz/d3plot").unwrap();
    assert_eq!((model.coordinates.len(), model.shells.len(), model.parts.len()), (17, 10, 2));
    assert_eq!(list_states(&model, &[&bytes], "fuzz/d3plot").unwrap().states.len(), 2);
}

#[test]
fn a_family_cut_at_every_length_gives_its_complete_states_or_an_error() {
    let (bytes, geometry) = family();
    let whole = parse_model(&bytes, "fuzz/d3plot").unwrap();
    let state = (bytes.len() - geometry) / 2;
    for len in 0..=bytes.len() {
        let cut = &bytes[..len];
        match parse_model(cut, "fuzz/d3plot") {
            Ok(model) => {
                assert_eq!(model.coordinates, whole.coordinates, "cut at {len}");
                let listed = list_states(&model, &[cut], "fuzz/d3plot").unwrap();
                let complete = len.saturating_sub(geometry) / state;
                assert_eq!(listed.states.len(), complete, "cut at {len}");
            }
            Err(e) => assert!(len < geometry, "cut at {len} after the geometry: {e}"),
        }
    }
}

#[test]
fn cosmas_own_vtk_reads_back_as_the_mesh_it_wrote() {
    let mesh = TriMesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [9.0, 9.0, 9.0]],
        faces: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tetra.vtk");
    write_mesh(&path, &mesh, Some(&Scalars::per_face("score", vec![0.1, 0.2, 0.3, 0.4]))).unwrap();
    assert_eq!(read_mesh(&path).unwrap(), mesh, "an unreferenced vertex and the face order survive");
    check_vtk(VTK.as_bytes());
    // A quad is split along its shorter diagonal (here both are equal: 0-2).
    std::fs::write(&path, VTK).unwrap();
    assert_eq!(read_mesh(&path).unwrap().faces, [[0, 1, 2], [0, 2, 3], [1, 4, 2]]);
}

/// 400 inputs per test.
fn config() -> ProptestConfig {
    ProptestConfig { cases: 400, ..ProptestConfig::default() }
}

fuzz! {

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        check_d3plot(&bytes);
        check_vtk(&bytes);
    }

    #[test]
    fn mutated_d3plot_headers_and_geometry_never_panic(edits in prop::collection::vec((any::<Index>(), any::<u8>()), 1..12)) {
        let (mut bytes, geometry) = family();
        for (at, value) in edits {
            // Most edits land in the control words and the geometry,
            // where the sizes of everything else come from.
            let i = at.index(geometry.min(bytes.len()));
            bytes[i] = value;
        }
        check_d3plot(&bytes);
    }

    #[test]
    fn mutated_control_words_never_panic(word in 0usize..64, value in prop_oneof![any::<i32>(), -3i32..100_000]) {
        let (mut bytes, _) = family();
        bytes[4 * word..4 * word + 4].copy_from_slice(&value.to_le_bytes());
        check_d3plot(&bytes);
    }

    #[test]
    fn mutated_vtk_never_panics(edits in prop::collection::vec((any::<Index>(), any::<u8>()), 1..8)) {
        let mut bytes = VTK.as_bytes().to_vec();
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        check_vtk(&bytes);
    }
}
