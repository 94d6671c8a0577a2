//! cosma's network graphs against the published network's index tables
//! (`network-layout-r4.json` in the GALLOP data), used as test vectors.

mod common;

use cosma::model::graph;
use serde_json::Value;

fn ints(v: &Value) -> Vec<usize> {
    v.as_array().expect("array").iter().map(|x| x.as_u64().expect("integer") as usize).collect()
}

#[test]
fn graphs_pooling_and_unpooling_match_the_published_tables() {
    let Some(dir) = common::gallop_dir("graphs_pooling_and_unpooling_match_the_published_tables") else { return };
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("network-layout-r4.json")).unwrap()).unwrap();
    let rows = graph::level_rows(4);
    for (level, r) in [("4", rows[0]), ("3", rows[1]), ("2", rows[2])] {
        let l = &json["levels"][level];
        assert_eq!(l["num_vertices"].as_u64().unwrap() as usize, graph::triangle_nodes(r), "level {level}");
        let edges: Vec<(usize, usize)> = l["edges_undirected_i_lt_j"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| (e[0].as_u64().unwrap() as usize, e[1].as_u64().unwrap() as usize))
            .collect();
        let mut edges = edges;
        edges.sort_unstable();
        assert_eq!(graph::triangle_edges(r), edges, "level {level}");
    }
    assert_eq!(graph::top_pooling_mask(4), ints(&json["levels"]["4"]["pooling_mask"]));
    assert_eq!(graph::middle_pooling_mask(4), ints(&json["levels"]["3"]["pooling_mask"]));
    assert_eq!(graph::middle_pooling_mask(4), ints(&json["PAD_2NDLEVEL_POOLING_MASK_4"]));
    assert_eq!(graph::middle_pad_source(4), ints(&json["pad_mapping_RF"]["4"]));
    assert_eq!(graph::middle_pad_source(3), ints(&json["pad_mapping_RF"]["3"]));
}
