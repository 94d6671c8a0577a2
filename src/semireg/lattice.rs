//! Integer coordinates on a regular patch and the published padded layout.
//!
//! A patch of refinement level `L` is the triangle of a base face `(f0, f1,
//! f2)` after `L` rounds of 1-to-4 subdivision: `n = 2^L` edges per side,
//! `(n+1)(n+2)/2` nodes. A node is named by its integer barycentric weights
//! `w = [w0, w1, w2]` (weights of `f0`, `f1`, `f2`, summing to `n`). Padding
//! nodes have negative weights: the padded patch is every lattice node within
//! hex distance 2 of the triangle, i.e. all weights `>= -2` and the negative
//! parts summing to at most 2.
//!
//! **Grid order** (how [`super::SemiRegular`] stores a patch): rows from
//! corner `f1` towards the edge `f0 f2`, row `t = n - w1`, and in a row `w2`
//! increasing, so node `(t, w2)` has index `t(t+1)/2 + w2`.
//!
//! **Stored order** (the network input, [`PaddedLayout`]): the order of the
//! published spectral CoSMA patches. They were laid out on a hexagonal array
//! with corner `f1` top left, `f0` bottom left and `f2` on the right; column
//! `C = 2 + w2`, row `R = 2 + w0 + floor(w2 / 2)`; nodes are stored row by
//! row. At `L = 4` that is 267 nodes: 153 on the patch and 114 padding. The
//! network reads them as the full triangle of `n + 7` rows (276 nodes at
//! `L = 4`), whose 9 corner tips, beyond hex distance 2, repeat stored nodes.

/// Edges per patch side at level `level`: `2^level`.
pub fn side(level: u32) -> usize {
    1usize << level
}

/// Nodes of an unpadded patch grid with `n` edges per side.
pub fn grid_len(n: usize) -> usize {
    (n + 1) * (n + 2) / 2
}

/// Grid index of the node with weights `w` (all in `0..=n`, summing to `n`).
pub fn grid_index(n: usize, w: [i32; 3]) -> usize {
    let t = n - w[1] as usize;
    t * (t + 1) / 2 + w[2] as usize
}

/// Weights of the node at grid index `idx`; inverse of [`grid_index`].
pub fn grid_weights(n: usize, idx: usize) -> [i32; 3] {
    // Largest t with t(t+1)/2 <= idx; rows are short, so a scan is fine.
    let mut t = 0;
    while (t + 1) * (t + 2) / 2 <= idx {
        t += 1;
    }
    let w2 = idx - t * (t + 1) / 2;
    [(t - w2) as i32, (n - t) as i32, w2 as i32]
}

/// Sum of the negative parts of `w`: the hex distance of the node from the
/// patch triangle.
pub fn distance_outside(w: [i32; 3]) -> i32 {
    w.iter().map(|&x| (-x).max(0)).sum()
}

/// Padding rings around a patch: the published network uses 2 (its first
/// Chebyshev layers see two rings beyond the patch).
pub const PADDING_RINGS: i32 = 2;

/// The stored layout of a padded patch at one level, shared by every patch
/// and every rotation (a rotation only changes which base corner is `f0`).
#[derive(Debug, Clone, PartialEq)]
pub struct PaddedLayout {
    level: u32,
    /// Weights per stored node, in stored (network input) order.
    cells: Vec<[i32; 3]>,
    /// Stored positions that lie on the patch grid, in stored order.
    unpadded: Vec<u32>,
    /// For each stored position on the grid, its grid index; `u32::MAX` for padding.
    grid_of_slot: Vec<u32>,
    /// For each node of the full `n + 7`-row triangle, the stored position it reads.
    network: Vec<u32>,
}

impl PaddedLayout {
    /// The layout for refinement level `level` (1 to 5 in practice).
    pub fn new(level: u32) -> Self {
        let n = side(level) as i32;
        let p = PADDING_RINGS;
        let mut cells = Vec::new();
        for w1 in -p..=n + p {
            for w2 in -p..=n + p {
                let w = [n - w1 - w2, w1, w2];
                if w[0] >= -p && distance_outside(w) <= p {
                    cells.push(w);
                }
            }
        }
        let key = |w: &[i32; 3]| (w[0] + w[2].div_euclid(2), w[2]);
        cells.sort_by_key(key);
        let mut unpadded = Vec::new();
        let mut grid_of_slot = Vec::with_capacity(cells.len());
        for (s, &w) in cells.iter().enumerate() {
            if distance_outside(w) == 0 {
                unpadded.push(s as u32);
                grid_of_slot.push(grid_index(n as usize, w) as u32);
            } else {
                grid_of_slot.push(u32::MAX);
            }
        }
        let slot_of = |w: [i32; 3]| cells.iter().position(|&c| c == w).expect("cell in layout") as u32;
        let mut network = Vec::new();
        let rows = n + 3 * p + 1;
        for t in 0..rows {
            let w1 = n + 2 * p - t;
            for w2 in -p..=t - p {
                let mut w = [n - w1 - w2, w1, w2];
                if distance_outside(w) > p {
                    // A tip beyond a corner: two weights are negative. The
                    // published tables read the node nearer the corner that
                    // keeps the -2 weights and lifts a -1 to 0 (or both -2
                    // to -1 at the very tip); the big weight takes the rest.
                    let big = (0..3).max_by_key(|&a| w[a]).expect("three weights");
                    let both_deepest = w.iter().filter(|&&x| x == -p).count() == 2;
                    for a in 0..3 {
                        if a != big && w[a] < 0 {
                            let lifted = if both_deepest {
                                -p + 1
                            } else if w[a] == -p {
                                -p
                            } else {
                                0
                            };
                            w[big] -= lifted - w[a];
                            w[a] = lifted;
                        }
                    }
                }
                network.push(slot_of(w));
            }
        }
        Self { level, cells, unpadded, grid_of_slot, network }
    }

    /// Refinement level the layout is for (patch side `2^level`).
    pub fn level(&self) -> u32 {
        self.level
    }

    /// Number of stored nodes (267 at level 4).
    pub fn len(&self) -> usize {
        self.cells.len()
    }

    /// Whether the layout is empty (never, for a level >= 0).
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// Weights (of the rotated corners) of every stored node, in stored order.
    pub fn cells(&self) -> &[[i32; 3]] {
        &self.cells
    }

    /// Stored positions on the patch grid, in stored order (153 at level 4).
    pub fn unpadded_slots(&self) -> &[u32] {
        &self.unpadded
    }

    /// Grid index of stored position `s`, or `None` for padding.
    pub fn grid_of_slot(&self, s: usize) -> Option<usize> {
        let g = self.grid_of_slot[s];
        (g != u32::MAX).then_some(g as usize)
    }

    /// For each node of the full padded triangle (`n + 7` rows, 276 nodes at
    /// level 4, row by row from the `f1` tip), the stored position it reads.
    pub fn network_map(&self) -> &[u32] {
        &self.network
    }

    /// Positions of the unpadded nodes among the network triangle's nodes
    /// (the published `NO_PADDING_INDICES`).
    pub fn network_unpadded(&self) -> Vec<u32> {
        let n = side(self.level) as i32;
        let p = PADDING_RINGS;
        let mut out = Vec::new();
        let mut k = 0u32;
        for t in 0..n + 3 * p + 1 {
            let w1 = n + 2 * p - t;
            for w2 in -p..=t - p {
                if distance_outside([n - w1 - w2, w1, w2]) == 0 {
                    out.push(k);
                }
                k += 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_index_round_trips() {
        for n in [1usize, 2, 4, 16] {
            for idx in 0..grid_len(n) {
                let w = grid_weights(n, idx);
                assert_eq!(w.iter().sum::<i32>(), n as i32);
                assert!(w.iter().all(|&x| x >= 0));
                assert_eq!(grid_index(n, w), idx);
            }
        }
        // Corner f1 first, then row 1 holds (f0 side, f2 side).
        assert_eq!(grid_weights(2, 0), [0, 2, 0]);
        assert_eq!(grid_weights(2, 1), [1, 1, 0]);
        assert_eq!(grid_weights(2, 2), [0, 1, 1]);
        assert_eq!(grid_weights(2, 3), [2, 0, 0]);
        assert_eq!(grid_weights(2, 5), [0, 0, 2]);
    }

    #[test]
    fn layout_sizes_follow_the_closed_forms() {
        for level in 1..=5 {
            let n = side(level);
            let l = PaddedLayout::new(level);
            // Full triangle of n + 7 rows minus 3 tips of 3 nodes.
            assert_eq!(l.len(), (n + 7) * (n + 8) / 2 - 9, "level {level}");
            assert_eq!(l.unpadded_slots().len(), grid_len(n));
            assert_eq!(l.network_map().len(), (n + 7) * (n + 8) / 2);
            assert_eq!(l.network_unpadded().len(), grid_len(n));
        }
        let l = PaddedLayout::new(4);
        assert_eq!((l.len(), l.unpadded_slots().len(), l.len() - 153), (267, 153, 114));
    }

    #[test]
    fn level_one_layout_by_hand() {
        // n = 2: the stored rows (R = 2 + w0 + floor(w2/2)) start with the tip
        // beyond f1 at w = (-1, 4, -1), then the two -2 nodes next to it.
        let l = PaddedLayout::new(1);
        assert_eq!(&l.cells()[..3], &[[-1, 4, -1], [-2, 4, 0], [-2, 3, 1]]);
        // The first grid node stored is corner f1.
        let first = l.unpadded_slots()[0] as usize;
        assert_eq!(l.cells()[first], [0, 2, 0]);
        assert_eq!(l.grid_of_slot(first), Some(0));
    }
}
