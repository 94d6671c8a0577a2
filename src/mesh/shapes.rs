//! Closed meshes built from formulas, with counts known by hand: test
//! fixtures across the crate and the demo's first meshes.

use super::TriMesh;

/// The regular icosahedron on the unit sphere: 12 vertices of valence 5,
/// 20 faces, closed. Every patch corner is irregular.
pub fn icosahedron() -> TriMesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let r = (1.0 + t * t).sqrt();
    let raw = [
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let positions = raw.iter().map(|p| p.map(|x: f64| x / r)).collect();
    let faces = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    TriMesh { positions, faces }
}

/// The icosahedron subdivided `level` times with its vertices pushed onto
/// the unit sphere: `10·4^level + 2` vertices, a closed, nearly uniform
/// triangulation of a sphere.
pub fn icosphere(level: u32) -> TriMesh {
    let mut m = icosahedron();
    for _ in 0..level {
        m.faces = super::refine::refine(&mut m.positions, &m.faces).0;
    }
    for p in &mut m.positions {
        let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        *p = p.map(|x| x / r);
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn icosahedron_is_closed_with_valence_five() {
        let m = icosahedron();
        m.validate().unwrap();
        let t = m.topology();
        assert_eq!((m.num_vertices(), t.edges().len(), m.num_faces()), (12, 30, 20));
        assert_eq!(t.boundary_edges().count(), 0);
        assert_eq!(t.valence_histogram().into_iter().collect::<Vec<_>>(), vec![(5, 12)]);
        for p in &m.positions {
            assert!(((p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() - 1.0).abs() < 1e-12);
        }
    }
}
