//! The mesh parsers must never panic: random bytes, mutated valid files and
//! hostile numbers all end in `Ok` or `Err`, and every `Ok` mesh passes
//! `TriMesh::validate`. Also checks that written files read back exactly.

use cosma::mesh::io::{parse_obj, parse_ply, write_obj, write_ply, Scalars};
use cosma::mesh::TriMesh;
use proptest::prelude::*;
use proptest::sample::{select, Index};
use proptest::test_runner::FileFailurePersistence;

#[path = "common/fuzz.rs"]
#[macro_use]
mod fuzz;

/// Feeds `bytes` to both parsers; a panic fails the test by itself.
fn check(bytes: &[u8]) {
    for (name, result) in [("obj", parse_obj(bytes, "fuzz.obj")), ("ply", parse_ply(bytes, "fuzz.ply"))] {
        if let Ok(mesh) = result {
            assert_eq!(mesh.validate(), Ok(()), "{name} parser returned an invalid mesh");
            assert!(!mesh.faces.is_empty());
        }
    }
}

const OBJ: &str = "# sample\r\nmtllib m.mtl\no thing\nv 0 0 0\nv 1 0 0 1\nv 1 1 0 0.5 0.5 0.5\nv 0 1 0\n\
                   vt 0 0\nvn 0 0 1\ng grp\ns 1\nusemtl red\nf 1/1/1 2/1/1 3/1/1 4/1/1\nf -4//1 -2//1 -1//1\n\
                   f 2/1 3/1 4/1\nl 1 2\n";

const PLY_ASCII: &str = "ply\nformat ascii 1.0\ncomment c\nelement vertex 4\nproperty float x\nproperty float y\n\
                         property float z\nproperty uchar red\nelement face 2\nproperty list uchar int vertex_indices\n\
                         end_header\n0 0 0 1\n1 0 0 2\n1 1 0 3\n0 1 0 4\n3 0 1 2\n4 0 1 2 3\n";

fn tetra() -> TriMesh {
    TriMesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        faces: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
    }
}

fn ply_binary_le() -> Vec<u8> {
    let mut buf = Vec::new();
    write_ply(&tetra(), Some(&Scalars::per_face("area", vec![0.5; 4])), &mut buf).unwrap();
    buf
}

fn ply_binary_be() -> Vec<u8> {
    let mut buf = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
        property float z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n"
        .to_vec();
    for c in [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0] {
        buf.extend_from_slice(&c.to_be_bytes());
    }
    buf.push(3);
    for i in [0u32, 1, 2] {
        buf.extend_from_slice(&i.to_be_bytes());
    }
    buf
}

fn samples() -> Vec<Vec<u8>> {
    vec![OBJ.as_bytes().to_vec(), PLY_ASCII.as_bytes().to_vec(), ply_binary_le(), ply_binary_be()]
}

#[test]
fn samples_parse() {
    let obj = parse_obj(OBJ.as_bytes(), "s.obj").unwrap();
    assert_eq!(obj.faces.len(), 4);
    assert_eq!(parse_ply(PLY_ASCII.as_bytes(), "s.ply").unwrap().faces.len(), 3);
    assert_eq!(parse_ply(&ply_binary_le(), "s.ply").unwrap(), tetra());
    assert_eq!(parse_ply(&ply_binary_be(), "s.ply").unwrap().faces, vec![[0, 1, 2]]);
}

#[test]
fn truncation_at_every_length() {
    for sample in samples() {
        for len in 0..=sample.len() {
            check(&sample[..len]);
        }
    }
}

/// OBJ lines with hostile numbers, inserted into a valid file.
const NASTY_OBJ: &[&str] = &[
    "f 1 2 4294967296",
    "f 1 2 4294967295",
    "f 1 2 -99999999999",
    "f 1 2 99999999999999999999",
    "f 1 2 -99999999999999999999",
    "f 1 2 -9223372036854775808",
    "f 1 2 9223372036854775807",
    "f 0 1 2",
    "f 1 1 2",
    "f 1 2",
    "f",
    "f 1/2/3/4 2 3",
    "f /1 2 3",
    "f 1// //2 3",
    "f -1 -2 -3",
    "f 1 2 3 4 5 6 7 8 9 10",
    "v nan 0 0",
    "v 0 inf 0",
    "v 0 0 -infinity",
    "v 1e999 0 0",
    "v 1e-999 0 0",
    "v 1 2",
    "v",
    "v 1 2 3 nan",
    "v 0x10 0 0",
    "v 1,5 0 0",
    "vt 0 0",
    "#",
    "\r",
    "\t",
    "usemtl",
    "curv 0 1",
    "\u{feff}v 0 0 0",
    "f 1 2 3 \\",
];

/// PLY header fragments to splice into headers.
const PLY_COUNTS: &[&str] =
    &["0", "1", "2", "3", "4", "255", "4294967295", "4294967296", "18446744073709551615", "99999999999999999999", "-1"];
const PLY_TYPES: &[&str] = &[
    "char",
    "uchar",
    "short",
    "ushort",
    "int",
    "uint",
    "float",
    "double",
    "int8",
    "uint32",
    "float64",
    "bogus",
    "list uchar int",
    "list uint uint",
    "list char char",
    "list float int",
    "list uchar float",
    "list int double",
];
const PLY_NAMES: &[&str] = &["x", "y", "z", "vertex_indices", "vertex_index", "red", "nx"];
const PLY_ELEMENTS: &[&str] = &["vertex", "face", "edge", "material"];
const PLY_FORMATS: &[&str] = &["ascii", "binary_little_endian", "binary_big_endian"];
const PLY_ASCII_TOKENS: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "4",
    "-1",
    "255",
    "256",
    "4294967295",
    "4294967296",
    "1e999",
    "-1e999",
    "nan",
    "1.5",
    "+2",
    "99999999999999999999",
    "",
    "\n",
    "\r\n",
    " ",
];

/// An element line's name and count, and its properties as (type, name).
type ElementSpec<'a> = (&'a str, &'a str, Vec<(&'a str, &'a str)>);

fn ply_header(format: &str, elements: &[ElementSpec]) -> String {
    let mut h = format!("ply\nformat {format} 1.0\n");
    for (name, count, props) in elements {
        h += &format!("element {name} {count}\n");
        for (ty, pname) in props {
            h += &format!("property {ty} {pname}\n");
        }
    }
    h + "end_header\n"
}

fn valid_header(format: &str) -> String {
    ply_header(
        format,
        &[
            ("vertex", "3", vec![("float", "x"), ("float", "y"), ("float", "z")]),
            ("face", "1", vec![("list uchar int", "vertex_indices")]),
        ],
    )
}

fn element_strategy() -> impl Strategy<Value = ElementSpec<'static>> {
    (select(PLY_ELEMENTS), select(PLY_COUNTS), prop::collection::vec((select(PLY_TYPES), select(PLY_NAMES)), 0..5))
}

fn obj_token() -> impl Strategy<Value = String> {
    prop_oneof![
        (-6i64..8).prop_map(|i| i.to_string()),
        any::<i64>().prop_map(|i| i.to_string()),
        any::<u64>().prop_map(|i| format!("{i}0")),
        any::<f64>().prop_map(|x| x.to_string()),
        ((-4i64..6), (-2i64..3)).prop_map(|(a, b)| format!("{a}/{b}")),
        ((-4i64..6), (-2i64..3)).prop_map(|(a, c)| format!("{a}//{c}")),
        (-4i64..6).prop_map(|a| format!("{a}/1/1")),
        select(&["/", "//", "1/", "nan", "inf", "-", "+", "1e", "#", "é"][..]).prop_map(str::to_string),
    ]
}

fn obj_line() -> impl Strategy<Value = String> {
    let end = select(&["\n", "\r\n", "\n\n"][..]);
    let index = prop_oneof![
        12 => (1i64..6).prop_map(|i| i.to_string()),
        6 => (-4i64..0).prop_map(|i| i.to_string()),
        1 => obj_token(),
    ];
    let corner =
        (index, select(&["", "", "/1", "//1", "/1/1", "/", "/1/1/1"][..])).prop_map(|(i, tail)| format!("{i}{tail}"));
    let coord = prop_oneof![30 => (-9i32..10).prop_map(|i| (f64::from(i) / 4.0).to_string()), 1 => obj_token()];
    prop_oneof![
        // Mostly well-formed statements, so that a fair share of files make
        // meshes, with hostile values mixed in.
        6 => (prop::array::uniform3(coord), end.clone()).prop_map(|(xyz, end)| format!("v {}{end}", xyz.join(" "))),
        6 => (prop::collection::vec(corner, 3..5), end.clone()).prop_map(|(c, end)| format!("f {}{end}", c.join(" "))),
        1 => (
            select(&["v", "f", "vt", "vn", "#", "o", "g", "s", "l", "", "x", "F", "vv"][..]),
            prop::collection::vec(obj_token(), 0..6),
            select(&["\n", "\r\n", "\r", "\n\n"][..]),
        )
            .prop_map(|(k, tokens, end)| format!("{k} {}{end}", tokens.join(" "))),
    ]
}

/// Replaces `edits` tokens of a PLY header by hostile ones, keeping the
/// payload, so that a nearly valid header meets a payload it no longer fits.
fn mutate_ply_header(bytes: &[u8], edits: &[(Index, Index, &str)]) -> Vec<u8> {
    let split = bytes.windows(11).position(|w| w == b"end_header\n").map_or(bytes.len(), |i| i + 11);
    let (header, payload) = bytes.split_at(split);
    let header = String::from_utf8(header.to_vec()).unwrap();
    let mut lines: Vec<Vec<String>> = header.lines().map(|l| l.split(' ').map(str::to_string).collect()).collect();
    for (line, token, replacement) in edits {
        let n = lines.len();
        let tokens = &mut lines[line.index(n)];
        let i = token.index(tokens.len());
        tokens[i] = replacement.to_string();
    }
    let mut out: Vec<u8> = lines.iter().map(|t| t.join(" ") + "\n").collect::<String>().into_bytes();
    out.extend_from_slice(payload);
    out
}

const PLY_HEADER_TOKENS: &[&str] = &[
    "0",
    "1",
    "2",
    "3",
    "4",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "99999999999999999999",
    "-1",
    "char",
    "uchar",
    "int",
    "uint",
    "float",
    "double",
    "list",
    "bogus",
    "x",
    "y",
    "z",
    "vertex",
    "face",
    "vertex_indices",
    "vertex_index",
    "ascii",
    "binary_little_endian",
    "binary_big_endian",
    "1.0",
    "element",
    "property",
    "comment",
    "",
];

/// Small valid meshes with awkward but finite coordinates.
fn mesh_strategy() -> impl Strategy<Value = TriMesh> {
    use prop::num::f64::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
    let coord = POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO;
    (3usize..12).prop_flat_map(move |n| {
        let corners = Just((0..n as u32).collect::<Vec<_>>()).prop_shuffle().prop_map(|v| [v[0], v[1], v[2]]);
        (prop::collection::vec(prop::array::uniform3(coord), n), prop::collection::vec(corners, 1..10))
            .prop_map(|(positions, faces)| TriMesh { positions, faces })
    })
}

/// 1024 inputs per test (about a second in debug builds). A failing case
/// is saved next to this file as `mesh_io_fuzz.regressions` (the default
/// location needs a lib.rs beside the test).
fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 1024,
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource("regressions"))),
        ..ProptestConfig::default()
    }
}

fuzz! {

    #[test]
    fn random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        check(&bytes);
    }

    #[test]
    fn random_text_after_a_keyword(prefix in select(&["v ", "f ", "ply\n", "ply\nformat ascii 1.0\n"][..]),
                                   text in "[ -~\t\r\n]{0,200}") {
        check(format!("{prefix}{text}").as_bytes());
    }

    #[test]
    fn valid_ply_header_then_random_payload(format in select(PLY_FORMATS),
                                            payload in prop::collection::vec(any::<u8>(), 0..256)) {
        let mut bytes = valid_header(format).into_bytes();
        bytes.extend_from_slice(&payload);
        check(&bytes);
    }

    #[test]
    fn byte_flips(sample in 0usize..4, flips in prop::collection::vec((any::<Index>(), any::<u8>()), 1..8)) {
        let mut bytes = samples().swap_remove(sample);
        for (at, xor) in flips {
            let i = at.index(bytes.len());
            bytes[i] ^= xor.max(1);
        }
        check(&bytes);
    }

    #[test]
    fn byte_insertions_and_deletions(sample in 0usize..4, edits in prop::collection::vec((any::<Index>(), any::<Option<u8>>()), 1..6)) {
        let mut bytes = samples().swap_remove(sample);
        for (at, edit) in edits {
            let i = at.index(bytes.len() + 1);
            match edit {
                Some(b) => bytes.insert(i, b),
                None if i < bytes.len() => { bytes.remove(i); }
                None => {}
            }
        }
        check(&bytes);
    }

    #[test]
    fn nasty_obj_lines(lines in prop::collection::vec((any::<Index>(), select(NASTY_OBJ)), 1..4)) {
        let mut file: Vec<String> = OBJ.lines().map(str::to_string).collect();
        for (at, line) in lines {
            let i = at.index(file.len() + 1);
            file.insert(i, line.to_string());
        }
        check(file.join("\n").as_bytes());
    }

    #[test]
    fn random_obj_statements(lines in prop::collection::vec(obj_line(), 0..12)) {
        check(format!("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 1\n{}", lines.concat()).as_bytes());
    }

    #[test]
    fn random_ply_headers_with_ascii_payload(format in select(PLY_FORMATS),
                                             elements in prop::collection::vec(element_strategy(), 0..4),
                                             tokens in prop::collection::vec(select(PLY_ASCII_TOKENS), 0..40)) {
        let mut bytes = ply_header(format, &elements).into_bytes();
        bytes.extend_from_slice(tokens.join(" ").as_bytes());
        check(&bytes);
    }

    #[test]
    fn random_ply_headers_with_binary_payload(format in select(PLY_FORMATS),
                                              elements in prop::collection::vec(element_strategy(), 0..4),
                                              payload in prop::collection::vec(any::<u8>(), 0..128)) {
        let mut bytes = ply_header(format, &elements).into_bytes();
        bytes.extend_from_slice(&payload);
        check(&bytes);
    }

    #[test]
    fn ply_ascii_with_hostile_values(vertex in prop::collection::vec(prop_oneof![3 => select(&["0", "1", "-2.5"][..]), 1 => select(PLY_ASCII_TOKENS)], 3),
                                     face in prop::collection::vec(prop_oneof![3 => select(&["0", "1", "2", "3"][..]), 1 => select(PLY_ASCII_TOKENS)], 4),
                                     extra in prop::collection::vec(select(PLY_ASCII_TOKENS), 0..2)) {
        let mut text = valid_header("ascii");
        text += "0 0 0\n1 0 0\n";
        text += &format!("{}\n{} {}\n", vertex.join(" "), face.join(" "), extra.join(" "));
        check(text.as_bytes());
    }

    #[test]
    fn ply_header_token_mutations(sample in 1usize..4,
                                  edits in prop::collection::vec((any::<Index>(), any::<Index>(), select(PLY_HEADER_TOKENS)), 1..3)) {
        check(&mutate_ply_header(&samples().swap_remove(sample), &edits));
    }

    #[test]
    fn obj_round_trip_is_exact(mesh in mesh_strategy()) {
        let mut buf = Vec::new();
        write_obj(&mesh, &mut buf).unwrap();
        let back = parse_obj(&buf, "rt.obj").unwrap();
        prop_assert_eq!(&back, &mesh);
        for (a, b) in back.positions.iter().flatten().zip(mesh.positions.iter().flatten()) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
    }

    #[test]
    fn ply_round_trip_is_exact(mesh in mesh_strategy()) {
        let scalars = Scalars::per_vertex("err", (0..mesh.positions.len()).map(|i| i as f64).collect());
        let mut buf = Vec::new();
        write_ply(&mesh, Some(&scalars), &mut buf).unwrap();
        let back = parse_ply(&buf, "rt.ply").unwrap();
        prop_assert_eq!(&back, &mesh);
        for (a, b) in back.positions.iter().flatten().zip(mesh.positions.iter().flatten()) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}
