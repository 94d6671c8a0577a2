//! Meshes cosma generates itself, for the demo, the tests and benchmarks:
//! no shipped data file is needed to try any command.
//!
//! [`crash`] generates a whole crash campaign (irregular solver-like meshes
//! of a rail and a crossmember over many runs and timesteps, with a known
//! branching instability) and writes its ground truth.

pub mod crash;
#[cfg(test)]
mod crash_tests;

use cosma::mesh::TriMesh;

/// A thin-walled rectangular tube along x, open at both ends, like a front
/// rail of a car body: `width` x `height` cross-section, `length` long,
/// `around` segments round the section (a multiple of 4, split evenly over
/// the four sides) and `along` segments along the axis. Quads are split on
/// alternating diagonals, so the walls mix valences 4, 6 and 8 and the two
/// open ends are boundary loops.
pub fn rail(width: f64, height: f64, length: f64, around: usize, along: usize) -> TriMesh {
    let around = around.max(4).div_ceil(4) * 4;
    let along = along.max(1);
    let per_side = around / 4;
    let section: Vec<[f64; 2]> = (0..around)
        .map(|k| {
            let (side, t) = (k / per_side, (k % per_side) as f64 / per_side as f64);
            let (w, h) = (width / 2.0, height / 2.0);
            match side {
                0 => [-w + t * width, -h],
                1 => [w, -h + t * height],
                2 => [w - t * width, h],
                _ => [-w, h - t * height],
            }
        })
        .collect();
    let mut positions = Vec::with_capacity(around * (along + 1));
    for i in 0..=along {
        let x = length * i as f64 / along as f64;
        positions.extend(section.iter().map(|&[y, z]| [x, y, z]));
    }
    let id = |i: usize, k: usize| (i * around + k % around) as u32;
    let mut faces = Vec::with_capacity(2 * around * along);
    for i in 0..along {
        for k in 0..around {
            let (a, b, c, d) = (id(i, k), id(i, k + 1), id(i + 1, k + 1), id(i + 1, k));
            if (i + k) % 2 == 0 {
                faces.push([a, b, c]);
                faces.push([a, c, d]);
            } else {
                faces.push([a, b, d]);
                faces.push([b, c, d]);
            }
        }
    }
    TriMesh { positions, faces }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rail_is_an_open_tube() {
        let m = rail(0.1, 0.08, 0.6, 8, 6);
        m.validate().unwrap();
        let t = m.topology();
        assert_eq!((m.num_vertices(), m.num_faces()), (8 * 7, 2 * 8 * 6));
        // Two boundary loops of 8 edges each; V - E + F = 0 for a tube.
        assert_eq!(t.boundary_edges().count(), 16);
        assert_eq!(m.num_vertices() as i64 - t.edges().len() as i64 + m.num_faces() as i64, 0);
        assert_eq!(t.non_manifold_edges().count(), 0);
    }
}
