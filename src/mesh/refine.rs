//! Midpoint refinement: every triangle split 1-to-4 at its edge midpoints,
//! with the children of a face at fixed places, so that the face a refined
//! face came from is known without a table. `semireg` builds semi-regular
//! meshes from it; [`super::shapes`] the sphere.

use super::Topology;

/// One 1-to-4 step: appends one midpoint per edge of `faces` to `positions`
/// (edge `e` of the returned topology gets vertex `old_len + e`) and returns
/// the refined faces in cosma's order with the topology of the old faces.
pub fn refine(positions: &mut Vec<[f64; 3]>, faces: &[[u32; 3]]) -> (Vec<[u32; 3]>, Topology) {
    let topo = Topology::new(positions.len(), faces);
    let offset = positions.len() as u32;
    positions.extend(
        topo.edges()
            .iter()
            .map(|&[a, b]| {
                let (p, q) = (positions[a as usize], positions[b as usize]);
                [0.5 * (p[0] + q[0]), 0.5 * (p[1] + q[1]), 0.5 * (p[2] + q[2])]
            })
            .collect::<Vec<_>>(),
    );
    let mid = |a: u32, b: u32| offset + topo.edge_index(a, b).expect("edge of the mesh") as u32;
    let nf = faces.len();
    let mut next = vec![[0u32; 3]; 4 * nf];
    for (j, &[a0, a1, a2]) in faces.iter().enumerate() {
        let (m01, m12, m20) = (mid(a0, a1), mid(a1, a2), mid(a2, a0));
        next[j] = [a0, m01, m20];
        next[nf + j] = [a1, m12, m01];
        next[2 * nf + j] = [a2, m20, m12];
        next[3 * nf + j] = [m01, m12, m20];
    }
    (next, topo)
}

/// The base face (patch) of face `face` of a mesh refined from
/// `base_faces` faces by [`refine`]: each step puts the children of face
/// `j` of `nf` at `j`, `nf + j`, `2 nf + j` and `3 nf + j`.
pub fn patch_of_refined(face: usize, base_faces: usize) -> u32 {
    (face % base_faces.max(1)) as u32
}
