//! Adjacency of a triangle mesh: unique edges with the faces on each, vertex
//! rings and the boundary / non-manifold classification.
//!
//! Everything is stored in compressed (CSR) arrays built by one sort, so a
//! 30k-face mesh costs a few milliseconds and no per-vertex allocations.

use std::collections::BTreeMap;

/// The faces that share one edge (1 on a boundary, 2 inside a manifold
/// surface, more on a non-manifold edge).
pub type EdgeFaces<'a> = &'a [u32];

/// Adjacency tables of a mesh; see [`super::TriMesh::topology`].
#[derive(Debug, Clone)]
pub struct Topology {
    num_vertices: usize,
    /// Unique undirected edges, `[low, high]`, sorted.
    edges: Vec<[u32; 2]>,
    /// CSR: faces of edge `e` are `edge_face_ids[edge_face_start[e]..edge_face_start[e + 1]]`.
    edge_face_start: Vec<u32>,
    edge_face_ids: Vec<u32>,
    /// CSR: edges incident to vertex `v` (indices into `edges`).
    vertex_edge_start: Vec<u32>,
    vertex_edge_ids: Vec<u32>,
    /// CSR: faces incident to vertex `v`.
    vertex_face_start: Vec<u32>,
    vertex_face_ids: Vec<u32>,
}

/// How many vertices have each valence (number of distinct neighbours).
pub type ValenceHistogram = BTreeMap<usize, usize>;

fn csr(n: usize, pairs: &mut [(u32, u32)]) -> (Vec<u32>, Vec<u32>) {
    pairs.sort_unstable();
    let mut start = vec![0u32; n + 1];
    for &(k, _) in pairs.iter() {
        start[k as usize + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    (start, pairs.iter().map(|&(_, v)| v).collect())
}

impl Topology {
    /// Builds the tables for `num_vertices` vertices and `faces` (whose ids
    /// must be below `num_vertices`; see [`super::TriMesh::validate`]).
    pub fn new(num_vertices: usize, faces: &[[u32; 3]]) -> Self {
        let mut corner_edges: Vec<(u32, u32, u32)> = Vec::with_capacity(3 * faces.len());
        for (f, t) in faces.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                corner_edges.push((a.min(b), a.max(b), f as u32));
            }
        }
        corner_edges.sort_unstable();
        let mut edges: Vec<[u32; 2]> = Vec::with_capacity(corner_edges.len() / 2 + 1);
        let mut edge_face_start = vec![0u32];
        let mut edge_face_ids = Vec::with_capacity(corner_edges.len());
        for &(a, b, f) in &corner_edges {
            if edges.last() != Some(&[a, b]) {
                if !edges.is_empty() {
                    edge_face_start.push(edge_face_ids.len() as u32);
                }
                edges.push([a, b]);
            }
            edge_face_ids.push(f);
        }
        if !edges.is_empty() {
            edge_face_start.push(edge_face_ids.len() as u32);
        }
        let mut ve: Vec<(u32, u32)> = Vec::with_capacity(2 * edges.len());
        for (e, &[a, b]) in edges.iter().enumerate() {
            ve.push((a, e as u32));
            ve.push((b, e as u32));
        }
        let (vertex_edge_start, vertex_edge_ids) = csr(num_vertices, &mut ve);
        let mut vf: Vec<(u32, u32)> = Vec::with_capacity(3 * faces.len());
        for (f, t) in faces.iter().enumerate() {
            for &v in t {
                vf.push((v, f as u32));
            }
        }
        let (vertex_face_start, vertex_face_ids) = csr(num_vertices, &mut vf);
        Self {
            num_vertices,
            edges,
            edge_face_start,
            edge_face_ids,
            vertex_edge_start,
            vertex_edge_ids,
            vertex_face_start,
            vertex_face_ids,
        }
    }

    /// Unique undirected edges as `[low, high]`, sorted.
    pub fn edges(&self) -> &[[u32; 2]] {
        &self.edges
    }

    /// Index of edge `{a, b}` in [`Topology::edges`], if it exists.
    pub fn edge_index(&self, a: u32, b: u32) -> Option<usize> {
        self.edges.binary_search(&[a.min(b), a.max(b)]).ok()
    }

    /// The faces on edge `e`, in increasing face order.
    pub fn edge_faces(&self, e: usize) -> EdgeFaces<'_> {
        &self.edge_face_ids[self.edge_face_start[e] as usize..self.edge_face_start[e + 1] as usize]
    }

    /// The faces on edge `{a, b}` (empty if there is no such edge).
    pub fn faces_on_edge(&self, a: u32, b: u32) -> EdgeFaces<'_> {
        self.edge_index(a, b).map_or(&[], |e| self.edge_faces(e))
    }

    /// Edges with exactly one face.
    pub fn boundary_edges(&self) -> impl Iterator<Item = [u32; 2]> + '_ {
        (0..self.edges.len()).filter(|&e| self.edge_faces(e).len() == 1).map(|e| self.edges[e])
    }

    /// Edges with more than two faces.
    pub fn non_manifold_edges(&self) -> impl Iterator<Item = [u32; 2]> + '_ {
        (0..self.edges.len()).filter(|&e| self.edge_faces(e).len() > 2).map(|e| self.edges[e])
    }

    /// Whether vertex `v` lies on a boundary edge.
    pub fn is_boundary_vertex(&self, v: u32) -> bool {
        self.vertex_edges(v).iter().any(|&e| self.edge_faces(e as usize).len() == 1)
    }

    fn vertex_edges(&self, v: u32) -> &[u32] {
        let v = v as usize;
        &self.vertex_edge_ids[self.vertex_edge_start[v] as usize..self.vertex_edge_start[v + 1] as usize]
    }

    /// The neighbours of `v` (the other ends of its edges), in increasing order.
    pub fn neighbours(&self, v: u32) -> impl Iterator<Item = u32> + '_ {
        self.vertex_edges(v).iter().map(move |&e| {
            let [a, b] = self.edges[e as usize];
            if a == v {
                b
            } else {
                a
            }
        })
    }

    /// Number of distinct neighbours of `v`.
    pub fn valence(&self, v: u32) -> usize {
        self.vertex_edges(v).len()
    }

    /// The faces that use vertex `v`, in increasing order.
    pub fn vertex_faces(&self, v: u32) -> &[u32] {
        let v = v as usize;
        &self.vertex_face_ids[self.vertex_face_start[v] as usize..self.vertex_face_start[v + 1] as usize]
    }

    /// For face `f` with corners `t`, the faces across each of its edges
    /// `t[0]t[1]`, `t[1]t[2]`, `t[2]t[0]` (all other faces on that edge).
    pub fn face_neighbours<'a>(&'a self, f: u32, t: [u32; 3]) -> [impl Iterator<Item = u32> + 'a; 3] {
        [0, 1, 2].map(move |k| self.faces_on_edge(t[k], t[(k + 1) % 3]).iter().copied().filter(move |&g| g != f))
    }

    /// How many vertices have each valence; isolated vertices count as 0.
    pub fn valence_histogram(&self) -> ValenceHistogram {
        let mut h = ValenceHistogram::new();
        for v in 0..self.num_vertices {
            *h.entry(self.valence(v as u32)).or_default() += 1;
        }
        h
    }

    /// Number of vertices the tables were built for.
    pub fn num_vertices(&self) -> usize {
        self.num_vertices
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Tetrahedron: 4 vertices, 6 edges, 4 faces, every vertex of valence 3.
    fn tetra() -> Vec<[u32; 3]> {
        vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]
    }

    #[test]
    fn tetrahedron_is_closed_and_regular() {
        let t = Topology::new(4, &tetra());
        assert_eq!(t.edges().len(), 6);
        assert_eq!(t.boundary_edges().count(), 0);
        assert_eq!(t.non_manifold_edges().count(), 0);
        assert_eq!(t.valence_histogram(), BTreeMap::from([(3, 4)]));
        for e in 0..6 {
            assert_eq!(t.edge_faces(e).len(), 2);
        }
        assert_eq!(t.neighbours(0).collect::<Vec<_>>(), vec![1, 2, 3]);
        assert_eq!(t.vertex_faces(3), &[1, 2, 3]);
    }

    #[test]
    fn two_triangles_share_one_edge() {
        // 0-1-2 and 2-1-3 share edge {1, 2}.
        let faces = [[0, 1, 2], [2, 1, 3]];
        let t = Topology::new(4, &faces);
        assert_eq!(t.edges().len(), 5);
        assert_eq!(t.boundary_edges().count(), 4);
        assert_eq!(t.faces_on_edge(2, 1), &[0, 1]);
        let [a, b, c] = t.face_neighbours(0, faces[0]);
        assert_eq!((a.count(), b.collect::<Vec<_>>(), c.count()), (0, vec![1], 0));
        assert_eq!(t.valence(1), 3);
        assert!(t.is_boundary_vertex(3));
    }

    #[test]
    fn three_faces_on_one_edge_are_non_manifold() {
        let faces = [[0, 1, 2], [1, 0, 3], [0, 1, 4]];
        let t = Topology::new(5, &faces);
        assert_eq!(t.non_manifold_edges().collect::<Vec<_>>(), vec![[0, 1]]);
        assert_eq!(t.faces_on_edge(0, 1), &[0, 1, 2]);
    }

    #[test]
    fn isolated_vertex_has_valence_zero() {
        let t = Topology::new(4, &[[0, 1, 2]]);
        assert_eq!(t.valence_histogram(), BTreeMap::from([(0, 1), (2, 3)]));
    }
}
