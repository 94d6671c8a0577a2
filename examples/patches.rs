//! Using cosma as a library: refine a base mesh, cut it into padded patches
//! and gather one timestep's positions into the network's input layout.
//!
//! Run with `cargo run --release --example patches`.

use cosma::mesh::shapes::icosahedron;
use cosma::semireg::{subdivide, PatchSet, Rotation};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let base = icosahedron();
    let (structure, mesh) = subdivide(&base, 4)?;
    let patches = PatchSet::new(&structure, Rotation::ALL[0]);
    let positions: Vec<f32> = mesh.positions.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let mut input = vec![0f32; patches.num_patches() * patches.padded_len() * 3];
    let mut means = vec![0f32; patches.num_patches() * 3];
    patches.gather_centred(&positions, 3, &mut input, &mut means)?;
    println!(
        "{} vertices -> {} patches x {} stored nodes x 3 (zero-mean; patch 0 mean {:?})",
        mesh.num_vertices(),
        patches.num_patches(),
        patches.padded_len(),
        &means[..3]
    );
    // And back: the grid nodes of every patch, averaged where patches meet.
    let mut uncentred = input.clone();
    for (p, patch) in uncentred.chunks_exact_mut(patches.padded_len() * 3).enumerate() {
        for node in patch.chunks_exact_mut(3) {
            node.iter_mut().zip(&means[3 * p..3 * p + 3]).for_each(|(x, m)| *x += m);
        }
    }
    let mut back = vec![0f32; positions.len()];
    patches.reassemble_padded(&uncentred, 3, &mut back)?;
    let worst = back.iter().zip(&positions).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    println!("reassembled {} vertices, largest difference {worst:e}", back.len() / 3);
    Ok(())
}
