//! Small meshes with answers derivable by hand, shared by the unit tests.

use super::TriMesh;

pub fn triangle() -> TriMesh {
    TriMesh { positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], faces: vec![[0, 1, 2]] }
}

pub fn two_triangles() -> TriMesh {
    TriMesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]],
        faces: vec![[0, 1, 2], [2, 1, 3]],
    }
}

pub fn tetrahedron() -> TriMesh {
    TriMesh {
        positions: vec![[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]],
        faces: vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]],
    }
}

/// An open strip of `k` triangles along the x axis (all on the boundary).
pub fn strip(k: usize) -> TriMesh {
    let mut positions = Vec::new();
    for i in 0..=k.div_ceil(2) {
        positions.push([i as f64, 0.0, 0.0]);
        positions.push([i as f64 + 0.5, 1.0, 0.0]);
    }
    let faces =
        (0..k as u32).map(|t| if t % 2 == 0 { [t, t + 2, t + 1] } else { [t, t + 1, t + 2] }).collect::<Vec<_>>();
    let used = faces.iter().flatten().max().map_or(0, |&m| m as usize + 1);
    positions.truncate(used);
    TriMesh { positions, faces }
}

/// A closed fan: vertex 0 at the centre with valence `k`, rim 1..=k, and
/// the rim capped by a cone to vertex k+1 so every base vertex is interior.
pub fn double_cone(k: u32) -> TriMesh {
    use std::f64::consts::TAU;
    let mut positions = vec![[0.0, 0.0, 1.0]];
    for i in 0..k {
        let a = TAU * i as f64 / k as f64;
        positions.push([a.cos(), a.sin(), 0.0]);
    }
    positions.push([0.0, 0.0, -1.0]);
    let mut faces = Vec::new();
    for i in 0..k {
        let (a, b) = (1 + i, 1 + (i + 1) % k);
        faces.push([0, a, b]);
        faces.push([k + 1, b, a]);
    }
    TriMesh { positions, faces }
}

/// An open fan: centre 0 of valence `k` on a disc, rim 1..=k, no cap.
pub fn fan(k: u32) -> TriMesh {
    let mut m = double_cone(k);
    m.faces.retain(|f| f[0] == 0);
    m.positions.pop();
    m
}

/// Three triangles on the edge {0, 1}: a non-manifold "book".
pub fn book() -> TriMesh {
    TriMesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.5, -1.0, 0.0], [0.5, 0.0, 1.0]],
        faces: vec![[0, 1, 2], [1, 0, 3], [0, 1, 4]],
    }
}
