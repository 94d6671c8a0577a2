//! The GALLOP meshes against cosma's semi-regular structure: every timestep
//! ingests, patch counts match the paper, and cosma's padded patches hold the
//! published vertices in the published positions.

mod common;

use cosma::mesh::io::read_obj;
use cosma::semireg::{ingest, PaddedLayout, PatchSet, Rotation};
use serde_json::Value;

fn ints(v: &Value) -> Vec<i64> {
    v.as_array().expect("array").iter().map(|x| x.as_i64().expect("integer")).collect()
}

#[test]
fn layout_matches_the_published_network_tables() {
    let Some(dir) = common::gallop_dir("layout_matches_the_published_network_tables") else { return };
    let text = std::fs::read_to_string(dir.join("network-layout-r4.json")).unwrap();
    let json: Value = serde_json::from_str(&text).unwrap();
    let layout = PaddedLayout::new(4);
    let as_i64 = |v: &[u32]| v.iter().map(|&x| x as i64).collect::<Vec<_>>();
    assert_eq!(as_i64(layout.network_map()), ints(&json["PAD_INDEX_MAPPING_KS2_4"]));
    assert_eq!(as_i64(layout.unpadded_slots()), ints(&json["NO_PADDING_INDICES_ORIGINAL_4"]));
    assert_eq!(as_i64(&layout.network_unpadded()), ints(&json["NO_PADDING_INDICES_4"]));
    assert_eq!(json["levels"]["4"]["num_vertices"].as_u64(), Some(layout.network_map().len() as u64));
}

#[test]
fn every_timestep_ingests_and_matches_the_published_patches() {
    let Some(dir) = common::gallop_dir("every_timestep_ingests_and_matches_the_published_patches") else { return };
    for (animal, patches) in common::ANIMALS {
        let base = read_obj(dir.join(format!("base/{animal}.obj"))).unwrap();
        let mut first = None;
        for step in 0..48 {
            let path = dir.join(format!("runs/version_0/{animal}/gallop-{step:02}.obj"));
            let mesh = read_obj(&path).unwrap();
            let sr = ingest(&mesh, &base, Some(4)).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(sr.num_patches(), patches, "{animal}");
            match &first {
                None => first = Some(sr),
                // Same connectivity every step, so the same grids.
                Some(f) => assert!((0..patches).all(|p| f.grid(p) == sr.grid(p)), "{animal} step {step}"),
            }
        }
        let sr = first.unwrap();
        let text = std::fs::read_to_string(dir.join(format!("patches/{animal}.json"))).unwrap();
        let json: Value = serde_json::from_str(&text).unwrap();
        let to_face: Vec<usize> = ints(&json["patch_to_base_face"]).into_iter().map(|x| x as usize).collect();
        assert_eq!(to_face.len(), patches);
        for rot in Rotation::ALL {
            let set = PatchSet::new(&sr, rot);
            assert_eq!((set.padded_len(), set.unpadded_len()), (267, 153));
            let published = json["rotations"][rot.index().to_string()].as_array().unwrap();
            for (k, ids) in published.iter().enumerate() {
                let ids = ints(ids);
                let ours = set.padded(to_face[k]);
                let mut grid_nodes = 0;
                for (s, &id) in ids.iter().enumerate() {
                    let is_grid = set.layout().grid_of_slot(s).is_some();
                    assert_eq!(id >= 0, is_grid, "{animal} rotation {} patch {k} slot {s}", rot.index());
                    if id >= 0 {
                        assert_eq!(ours[s] as i64, id, "{animal} rotation {} patch {k} slot {s}", rot.index());
                        grid_nodes += 1;
                    }
                }
                assert_eq!(grid_nodes, 153);
            }
        }
    }
}
