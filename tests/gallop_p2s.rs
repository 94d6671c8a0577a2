//! P2S between GALLOP's semi-regular templates and their irregular reference
//! meshes, against the mean squared distances the data's README states.
//! Release mode is advised: the elephant reference has 42k vertices.

mod common;

use cosma::mesh::io::read_obj;
use cosma::mesh::p2s_symmetric;

/// README, "Frames": mean squared distance template → reference and
/// reference → template, per animal.
const STATED: [(&str, f64, f64); 3] =
    [("horse", 1.34e-5, 4.77e-5), ("camel", 2.09e-5, 9.33e-5), ("elephant", 3.72e-5, 1.24e-4)];

fn within(got: f64, want: f64, rel: f64) -> bool {
    (got - want).abs() <= rel * want
}

#[test]
fn template_and_reference_p2s_match_the_readme() {
    let Some(dir) = common::gallop_dir("template_and_reference_p2s_match_the_readme") else { return };
    // The same animals as the other GALLOP tests, in the same order.
    assert!(STATED.iter().map(|s| s.0).eq(common::ANIMALS.iter().map(|a| a.0)));
    let mut failures = Vec::new();
    for (animal, to_reference, to_template) in STATED {
        let template = read_obj(dir.join(format!("template/{animal}.obj"))).unwrap();
        let reference = read_obj(dir.join(format!("reference/{animal}.obj"))).unwrap();
        let r = p2s_symmetric(&template, &reference).unwrap();
        eprintln!(
            "{animal}: template -> reference mean {:.6e} max {:.3e} ({} points); \
             reference -> template mean {:.6e} max {:.3e} ({} points)",
            r.a_to_b.mean, r.a_to_b.max, r.a_to_b.count, r.b_to_a.mean, r.b_to_a.max, r.b_to_a.count
        );
        assert_eq!(r.a_to_b.count, template.num_vertices());
        assert_eq!(r.b_to_a.count, reference.num_vertices());
        // The README gives three significant digits; 2 % covers that rounding.
        for (dir, got, want) in [
            ("template -> reference", r.a_to_b.mean, to_reference),
            ("reference -> template", r.b_to_a.mean, to_template),
        ] {
            if !within(got, want, 0.02) {
                failures.push(format!("{animal} {dir}: got {got:.6e}, README {want:.3e}"));
            }
        }
    }
    // Collected so one run reports every animal, not only the first mismatch.
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
