//! `[parts]`: which shell parts of a whole-model run (a d3plot family or
//! whole-model VTK files) become components, and which parts are analysed
//! together as one. Validated into [`crate::source::parts::PartSelection`],
//! the type the sources select parts with.

use super::check::Check;
use crate::source::parts::{slug, PartGroup, PartSelection};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// `[parts]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PartsTable {
    /// Only these part ids; default empty (every shell part).
    pub include: Vec<i64>,
    /// Never these part ids; default empty.
    pub exclude: Vec<i64>,
    /// Parts analysed together as one component each; default none.
    pub groups: Vec<PartGroupTable>,
}

/// One `[[parts.groups]]` table as written; both keys are required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartGroupTable {
    /// The component's name.
    pub name: String,
    /// The part ids it joins.
    pub ids: Vec<i64>,
}

impl PartsTable {
    /// Checks `[parts]`; parts smaller than `min_triangles`
    /// (`remesh.base_faces`) will be skipped.
    pub(super) fn check(&self, c: &mut Check, min_triangles: usize) -> PartSelection {
        let mut grouped: HashMap<i64, usize> = HashMap::new();
        for (i, g) in self.groups.iter().enumerate() {
            if g.name.is_empty() || slug(&g.name) != g.name {
                c.error(
                    format!("parts.groups[{i}].name"),
                    format!(
                        "{:?} must be a component name: lower-case letters, digits, '_' and '-' ({:?} would do)",
                        g.name,
                        slug(&g.name)
                    ),
                );
            }
            if self.groups[..i].iter().any(|o| o.name == g.name) {
                c.error(format!("parts.groups[{i}].name"), format!("{:?} names two groups", g.name));
            }
            if g.ids.is_empty() {
                c.error(format!("parts.groups[{i}].ids"), "must list at least one part id");
            }
            for &id in &g.ids {
                if let Some(&first) = grouped.get(&id) {
                    c.error(format!("parts.groups[{i}].ids"), format!("part {id} is already in parts.groups[{first}]"));
                }
                grouped.insert(id, i);
            }
        }
        for id in self.include.iter().filter(|id| self.exclude.contains(id)) {
            c.warn(format!("parts.include and parts.exclude both list part {id}: it is excluded"));
        }
        PartSelection {
            include: self.include.clone(),
            exclude: self.exclude.clone(),
            groups: self.groups.iter().map(|g| PartGroup { name: g.name.clone(), ids: g.ids.clone() }).collect(),
            min_triangles,
        }
    }
}

/// `selection` in the file's shape (its `min_triangles` is `remesh.base_faces`,
/// not a key of `[parts]`).
pub(super) fn to_table(selection: &PartSelection) -> PartsTable {
    PartsTable {
        include: selection.include.clone(),
        exclude: selection.exclude.clone(),
        groups: selection.groups.iter().map(|g| PartGroupTable { name: g.name.clone(), ids: g.ids.clone() }).collect(),
    }
}

#[cfg(test)]
mod tests {
    use crate::config::testing::{parse, parse_error, problems};
    use crate::config::Config;

    #[test]
    fn part_groups_are_checked_by_key() {
        let ok = parse("[parts]\ninclude = [1, 2]\n[[parts.groups]]\nname = \"rails\"\nids = [1, 2]\n").unwrap();
        assert_eq!(ok.parts.include, [1, 2]);
        assert_eq!(ok.parts.groups[0].name, "rails");
        assert_eq!(ok.parts.min_triangles, ok.remesh.base_faces);
        assert_eq!(Config::validate(ok.to_raw()).unwrap(), ok);
        let bad = problems(
            "[[parts.groups]]\nname = \"Front Rails\"\nids = [1]\n[[parts.groups]]\nname = \"x\"\nids = [1]\n\
             [[parts.groups]]\nname = \"y\"\nids = []\n",
        );
        assert_eq!(bad.len(), 3, "{bad:?}");
        assert!(bad[0].contains("parts.groups[0].name") && bad[0].contains("\"front-rails\""), "{bad:?}");
        assert!(bad[1].contains("parts.groups[1].ids") && bad[1].contains("already in parts.groups[0]"), "{bad:?}");
        assert!(bad[2].contains("parts.groups[2].ids"), "{bad:?}");
        assert!(parse_error("[parts]\ngroup = []\n").contains("group"));
    }
}
