//! The fixed graphs of the network: padded patch triangles at the three
//! levels the network uses, their Chebyshev Laplacians, and the pooling and
//! unpooling maps between them, all as constant sparse matrices.
//!
//! A level's graph is a triangle of `rows` rows, node `(t, c)` (row `t`,
//! `0 <= c <= t`) at index `t(t+1)/2 + c`, with edges to `(t, c+1)`,
//! `(t+1, c)` and `(t+1, c+1)`. For a patch of refinement level `L`
//! (`n = 2^L`):
//!
//! - level `L`: the padded input, `n + 7` rows (276 nodes at `L = 4`; see
//!   [`crate::semireg::PaddedLayout::network_map`]);
//! - level `L-1`: the patch at half resolution with one ring of padding,
//!   `n/2 + 4` rows (78); its node `(t, c)` is level `L`'s node `(2t, 2c)`;
//! - level `L-2`: the patch at quarter resolution without padding, `n/4 + 1`
//!   rows (15); its node `(s, d)` is level `L-1`'s node `(2s + 2, 2d + 1)`.

use super::sparse::Csr;

/// Rows of the triangle at each network level for top level `level`:
/// `[top, middle, bottom]`.
pub fn level_rows(level: u32) -> [usize; 3] {
    let n = 1usize << level;
    [n + 7, n / 2 + 4, n / 4 + 1]
}

/// Nodes of a triangle with `rows` rows.
pub fn triangle_nodes(rows: usize) -> usize {
    rows * (rows + 1) / 2
}

fn idx(t: usize, c: usize) -> usize {
    t * (t + 1) / 2 + c
}

/// Undirected edges `(i, j)`, `i < j`, of the triangle graph with `rows` rows.
pub fn triangle_edges(rows: usize) -> Vec<(usize, usize)> {
    let mut e = Vec::new();
    for t in 0..rows {
        for c in 0..=t {
            if c < t {
                e.push((idx(t, c), idx(t, c + 1)));
            }
            if t + 1 < rows {
                e.push((idx(t, c), idx(t + 1, c)));
                e.push((idx(t, c), idx(t + 1, c + 1)));
            }
        }
    }
    e.iter_mut().for_each(|(a, b)| (*a, *b) = ((*a).min(*b), (*a).max(*b)));
    e.sort_unstable();
    e
}

fn adjacency(rows: usize) -> Vec<Vec<usize>> {
    let mut adj = vec![Vec::new(); triangle_nodes(rows)];
    for (a, b) in triangle_edges(rows) {
        adj[a].push(b);
        adj[b].push(a);
    }
    adj
}

/// The scaled Laplacian of Chebyshev convolution with the symmetric
/// normalisation and `lambda_max = 2` (PyTorch Geometric's `ChebConv`
/// default): `L^ = -D^{-1/2} A D^{-1/2}`, zero on the diagonal.
pub fn cheb_laplacian(rows: usize) -> Csr {
    let adj = adjacency(rows);
    let deg: Vec<f32> = adj.iter().map(|a| a.len() as f32).collect();
    let entries = adj.iter().enumerate().map(|(i, nbrs)| {
        let mut row: Vec<(usize, f32)> = nbrs.iter().map(|&j| (j, -1.0 / (deg[i] * deg[j]).sqrt())).collect();
        row.sort_unstable_by_key(|&(j, _)| j);
        row
    });
    Csr::from_rows(adj.len(), entries.collect())
}

/// Level-`L` nodes kept by pooling to level `L-1`, in level `L-1` order.
pub fn top_pooling_mask(level: u32) -> Vec<usize> {
    let [_, mid, _] = level_rows(level);
    (0..mid).flat_map(|t| (0..=t).map(move |c| idx(2 * t, 2 * c))).collect()
}

/// Level-`L-1` nodes kept by pooling to level `L-2`, in level `L-2` order.
pub fn middle_pooling_mask(level: u32) -> Vec<usize> {
    let [_, _, low] = level_rows(level);
    (0..low).flat_map(|s| (0..=s).map(move |d| idx(2 * s + 2, 2 * d + 1))).collect()
}

/// Average pooling that undoes a subdivision: each kept node becomes the
/// mean of itself and all its graph neighbours (all removed nodes).
pub fn avg_pool(rows: usize, kept: &[usize]) -> Csr {
    let adj = adjacency(rows);
    let entries = kept
        .iter()
        .map(|&k| {
            let w = 1.0 / (adj[k].len() + 1) as f32;
            let mut row: Vec<(usize, f32)> = adj[k].iter().map(|&j| (j, w)).chain([(k, w)]).collect();
            row.sort_unstable_by_key(|&(j, _)| j);
            row
        })
        .collect();
    Csr::from_rows(triangle_nodes(rows), entries)
}

/// Unpooling by subdivision from the `coarse_rows` triangle onto the fine
/// one: the coarse node at `place(t, c)` keeps its value, the fine node
/// between two coarse neighbours takes their mean. Fine nodes reached by
/// neither are left out (rows with no entry).
fn subdivide_map(
    coarse_rows: usize,
    fine_rows: usize,
    place: impl Fn(usize, usize) -> (usize, usize),
) -> Vec<Vec<(usize, f32)>> {
    let mut rows: Vec<Vec<(usize, f32)>> = vec![Vec::new(); triangle_nodes(fine_rows)];
    let mut pos = Vec::with_capacity(triangle_nodes(coarse_rows));
    for t in 0..coarse_rows {
        for c in 0..=t {
            let (ft, fc) = place(t, c);
            rows[idx(ft, fc)] = vec![(idx(t, c), 1.0)];
            pos.push((ft, fc));
        }
    }
    for (a, b) in triangle_edges(coarse_rows) {
        let ((ta, ca), (tb, cb)) = (pos[a], pos[b]);
        rows[idx((ta + tb) / 2, (ca + cb) / 2)] = vec![(a.min(b), 0.5), (a.max(b), 0.5)];
    }
    rows
}

/// Unpooling from level `L-1` to level `L`: subdivision covers every node.
pub fn top_unpool(level: u32) -> Csr {
    let [top, mid, _] = level_rows(level);
    let rows = subdivide_map(mid, top, |t, c| (2 * t, 2 * c));
    debug_assert!(rows.iter().all(|r| !r.is_empty()));
    Csr::from_rows(triangle_nodes(mid), rows)
}

/// For the padded middle level, the node whose value each node copies
/// after unpooling: inner nodes (rows `2..=R-2`, columns `1..t-1`, the image
/// of the bottom level) keep their own; the padding ring copies an inner
/// neighbour. The published network's rule: the three top rows copy node
/// `(2, 1)`; in the upper half a row's end nodes copy their horizontal
/// neighbour, in the lower half the node below (left end: below-right);
/// the last row copies the row above (shifted left in its first half).
pub fn middle_pad_source(level: u32) -> Vec<usize> {
    let [_, r, _] = level_rows(level);
    let inner = |t: usize, c: usize| (2..=r - 2).contains(&t) && c >= 1 && c < t;
    fn resolve(r: usize, inner: &dyn Fn(usize, usize) -> bool, t: usize, c: usize) -> (usize, usize) {
        if inner(t, c) {
            return (t, c);
        }
        let last = r - 1;
        let next = if t <= 2 {
            (2, 1)
        } else if t < r / 2 {
            if c == 0 {
                (t, 1)
            } else {
                (t, t - 1)
            }
        } else if t < last {
            if c == 0 {
                (t + 1, 1)
            } else {
                (t + 1, t)
            }
        } else if c == 0 || 2 * c < last {
            (last - 1, c.saturating_sub(1).max(1))
        } else if c < last - 1 {
            (last - 1, c)
        } else {
            (last - 1, last - 2)
        };
        resolve(r, inner, next.0, next.1)
    }
    (0..r)
        .flat_map(|t| (0..=t).map(move |c| (t, c)))
        .map(|(t, c)| {
            let (a, b) = resolve(r, &inner, t, c);
            idx(a, b)
        })
        .collect()
}

/// Unpooling from level `L-2` to the padded level `L-1`: subdivision onto
/// the inner nodes, then the padding ring copies inner nodes
/// ([`middle_pad_source`]).
pub fn middle_unpool(level: u32) -> Csr {
    let [_, mid, low] = level_rows(level);
    let inner = subdivide_map(low, mid, |s, d| (2 * s + 2, 2 * d + 1));
    let rows = middle_pad_source(level).into_iter().map(|src| inner[src].clone()).collect();
    Csr::from_rows(triangle_nodes(low), rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_sizes_at_rl4() {
        let rows = level_rows(4);
        assert_eq!(rows.map(triangle_nodes), [276, 78, 15]);
        assert_eq!(top_pooling_mask(4).len(), 78);
        assert_eq!(middle_pooling_mask(4), vec![4, 11, 13, 22, 24, 26, 37, 39, 41, 43, 56, 58, 60, 62, 64]);
    }

    #[test]
    fn three_node_graph_laplacian_by_hand() {
        // Two rows: a triangle, every degree 2, so L^ = -A / 2.
        let l = cheb_laplacian(2);
        assert_eq!(l.to_dense(), vec![vec![0.0, -0.5, -0.5], vec![-0.5, 0.0, -0.5], vec![-0.5, -0.5, 0.0]]);
    }

    #[test]
    fn laplacian_is_symmetric_with_zero_diagonal() {
        let d = cheb_laplacian(5).to_dense();
        for (i, row) in d.iter().enumerate() {
            assert_eq!(row[i], 0.0);
            for (j, &v) in row.iter().enumerate() {
                assert_eq!(v, d[j][i]);
            }
        }
        // Node 0 (degree 2) and node 1 (degree 4): -1/sqrt(8).
        assert!((d[0][1] + 1.0 / 8f32.sqrt()).abs() < 1e-7);
    }

    #[test]
    fn pooling_a_level_one_triangle_by_hand() {
        // Three rows (6 nodes) pool to two rows (3 nodes): corner 0 has
        // neighbours 1 and 2, so it averages nodes 0, 1, 2.
        let p = avg_pool(3, &[0, 3, 5]).to_dense();
        let third = 1.0 / 3.0;
        assert_eq!(p[0], vec![third, third, third, 0.0, 0.0, 0.0]);
        assert_eq!(p[1], vec![0.0, third, 0.0, third, third, 0.0]);
        // Unpooling back: corners copy, the three mid-edge nodes average.
        let u = Csr::from_rows(3, subdivide_map(2, 3, |t, c| (2 * t, 2 * c))).to_dense();
        assert_eq!(u[0], vec![1.0, 0.0, 0.0]);
        assert_eq!(u[1], vec![0.5, 0.5, 0.0]);
        assert_eq!(u[4], vec![0.0, 0.5, 0.5]);
        assert_eq!(u[5], vec![0.0, 0.0, 1.0]);
    }

    #[test]
    fn unpooling_rows_sum_to_one() {
        for level in 2..=5 {
            for m in [top_unpool(level), middle_unpool(level)] {
                for row in m.to_dense() {
                    assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
                }
            }
        }
    }
}
