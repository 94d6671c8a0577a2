//! Legacy VTK POLYDATA output through `vtkio`, the format ParaView opens
//! without plugins.

use std::io::Write;

use vtkio::model::{Attribute, Attributes, ByteOrder, DataSet, IOBuffer, PolyDataPiece, Version, VertexNumbers, Vtk};

use super::{IoError, ScalarLocation, Scalars};
use crate::mesh::TriMesh;

/// Writes `mesh` as an ASCII legacy VTK file (`DATASET POLYDATA`, double
/// `POINTS`, triangle `POLYGONS`), with `scalars` as a `SCALARS <name>
/// double 1` block (`LOOKUP_TABLE default`) under `POINT_DATA` or
/// `CELL_DATA`.
///
/// ASCII is chosen over binary because legacy binary must be big-endian and
/// the text form is easy to inspect; coordinates use shortest round-trip
/// formatting, so nothing is lost.
pub fn write_vtk<W: Write>(mesh: &TriMesh, scalars: Option<&Scalars>, mut out: W) -> Result<(), IoError> {
    if let Some(s) = scalars {
        s.check(mesh)?;
    }
    let too_large = || IoError::TooLarge {
        format: "VTK",
        msg: format!("{} faces exceed the 32-bit sizes of the legacy format", mesh.num_faces()),
    };
    let num_cells = u32::try_from(mesh.num_faces()).map_err(|_| too_large())?;
    // The legacy POLYGONS size line counts 4 numbers per triangle.
    num_cells.checked_mul(4).ok_or_else(too_large)?;
    let mut vertices = Vec::with_capacity(4 * mesh.num_faces());
    for f in &mesh.faces {
        vertices.push(3);
        vertices.extend_from_slice(f);
    }
    let mut data = Attributes::new();
    if let Some(s) = scalars {
        let attribute = Attribute::scalars(s.name.clone(), 1).with_data(IOBuffer::F64(s.values.clone()));
        match s.location {
            ScalarLocation::Vertex => data.point.push(attribute),
            ScalarLocation::Face => data.cell.push(attribute),
        }
    }
    let vtk = Vtk {
        version: Version::new((2, 0)),
        title: format!("cosma mesh: {} vertices, {} faces", mesh.num_vertices(), mesh.num_faces()),
        // Ignored by the ASCII writer.
        byte_order: ByteOrder::BigEndian,
        file_path: None,
        data: DataSet::inline(PolyDataPiece {
            points: IOBuffer::F64(mesh.positions.iter().flatten().copied().collect()),
            polys: Some(VertexNumbers::Legacy { num_cells, vertices }),
            data,
            ..Default::default()
        }),
    };
    let mut text = String::new();
    vtk.write_legacy_ascii(&mut text)
        .map_err(|e| IoError::Write { format: "VTK", source: std::io::Error::other(e.to_string()) })?;
    out.write_all(text.as_bytes()).and_then(|()| out.flush()).map_err(|source| IoError::Write { format: "VTK", source })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad() -> TriMesh {
        TriMesh {
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.5]],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn write(s: Option<&Scalars>) -> String {
        let mut buf = Vec::new();
        write_vtk(&quad(), s, &mut buf).unwrap();
        String::from_utf8(buf).unwrap()
    }

    #[test]
    fn header_geometry_and_point_scalars() {
        let text = write(Some(&Scalars::per_vertex("err", vec![0.25, 1.0, 2.0, 3.0])));
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "# vtk DataFile Version 2.0");
        assert_eq!(lines[2], "ASCII");
        assert!(lines.contains(&"DATASET POLYDATA"), "{text}");
        assert!(lines.contains(&"POINTS 4 double"), "{text}");
        assert!(lines.contains(&"0 0 0 1 0 0 1 1 0 0 1 0.5"), "{text}");
        assert!(lines.contains(&"POLYGONS 2 8"), "{text}");
        assert!(lines.contains(&"3 0 1 2 3 0 2 3"), "{text}");
        let at = lines.iter().position(|l| *l == "POINT_DATA 4").expect(&text);
        assert_eq!(lines[at + 1..at + 5], ["", "SCALARS err double 1", "LOOKUP_TABLE default", "0.25 1 2 3"], "{text}");
    }

    #[test]
    fn cell_scalars() {
        let text = write(Some(&Scalars::per_face("area", vec![0.5, 0.125])));
        let lines: Vec<&str> = text.lines().collect();
        let at = lines.iter().position(|l| *l == "CELL_DATA 2").expect(&text);
        assert_eq!(lines[at + 1..at + 5], ["", "SCALARS area double 1", "LOOKUP_TABLE default", "0.5 0.125"], "{text}");
        let point_data = lines.iter().position(|l| *l == "POINT_DATA 4").expect(&text);
        assert!(!lines[point_data..at].iter().any(|l| l.starts_with("SCALARS")), "{text}");
    }

    #[test]
    fn without_scalars_has_no_scalar_block() {
        let text = write(None);
        assert!(text.contains("POLYGONS 2 8"), "{text}");
        assert!(!text.contains("SCALARS"), "{text}");
    }

    #[test]
    fn refuses_mismatched_scalars() {
        let e = write_vtk(&quad(), Some(&Scalars::per_face("area", vec![1.0; 4])), Vec::new()).unwrap_err();
        assert!(matches!(e, IoError::ScalarLength { len: 4, expected: 2, .. }), "{e}");
    }
}
