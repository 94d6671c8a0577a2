//! `[remesh]`: how each component is remeshed once into its semi-regular
//! template, and how far a re-meshed part may lie from it. The range check
//! is shared with `cosma remesh`'s flags ([`check_remesh`]).

use super::check::Check;
use super::Problem;
use serde::{Deserialize, Serialize};

/// `[remesh]` as written; every key may be left out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RemeshTable {
    /// Refinement level; default 4.
    pub level: u32,
    /// Base faces (patches) asked for; default 100.
    pub base_faces: usize,
    /// Crease angle, degrees; default 80.
    pub crease_angle_deg: f64,
    /// Fraction of the bounding-box diagonal for mapping a run with other
    /// connectivity onto the stored template; default 0.01.
    pub variant_tolerance: f64,
}

impl Default for RemeshTable {
    fn default() -> Self {
        Self { level: 4, base_faces: 100, crease_angle_deg: 80.0, variant_tolerance: 0.01 }
    }
}

/// `[remesh]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Remesh {
    /// Refinement level, 1 to 5.
    pub level: u32,
    /// Base faces asked for, at least 4.
    pub base_faces: usize,
    /// Crease angle in degrees, in (0, 180]; 180 keeps only boundaries.
    pub crease_angle_deg: f64,
    /// Fraction of the bounding-box diagonal, in (0, 1], below which a run
    /// with other connectivity is projected onto the stored template.
    pub variant_tolerance: f64,
}

/// The names the remesh settings go by where they are checked: the file's
/// keys ([`RemeshNames::KEYS`]) or `cosma remesh`'s flags
/// ([`RemeshNames::FLAGS`]).
#[derive(Debug, Clone, Copy)]
pub struct RemeshNames {
    /// What the refinement level is called (`remesh.level`, `--level`).
    pub level: &'static str,
    /// What the base face count is called.
    pub base_faces: &'static str,
    /// What the crease angle is called.
    pub crease_angle_deg: &'static str,
}

impl RemeshNames {
    /// `[remesh]` in the configuration file.
    pub const KEYS: Self =
        Self { level: "remesh.level", base_faces: "remesh.base_faces", crease_angle_deg: "remesh.crease_angle_deg" };
    /// `cosma remesh`'s flags.
    pub const FLAGS: Self = Self { level: "--level", base_faces: "--base-faces", crease_angle_deg: "--crease-angle" };
}

/// The one range check of the remesh settings, used for `[remesh]` and by
/// `cosma remesh` for its flags: level 1 to 5, at least 4 base faces,
/// crease angle in (0, 180] (NaN fails). Each problem is named by `names`.
pub fn check_remesh(level: u32, base_faces: usize, crease_angle_deg: f64, names: RemeshNames) -> Vec<Problem> {
    let mut c = Check::default();
    c.range(names.level, level as u64, 1, 5);
    c.at_least(names.base_faces, base_faces as u64, 4);
    c.open_closed(names.crease_angle_deg, crease_angle_deg, 0.0, 180.0);
    c.problems
}

impl RemeshTable {
    pub(super) fn check(&self, c: &mut Check) -> Remesh {
        c.problems.extend(check_remesh(self.level, self.base_faces, self.crease_angle_deg, RemeshNames::KEYS));
        c.open_closed("remesh.variant_tolerance", self.variant_tolerance, 0.0, 1.0);
        Remesh {
            level: self.level,
            base_faces: self.base_faces,
            crease_angle_deg: self.crease_angle_deg,
            variant_tolerance: self.variant_tolerance,
        }
    }
}

impl Remesh {
    pub(super) fn to_table(&self) -> RemeshTable {
        RemeshTable {
            level: self.level,
            base_faces: self.base_faces,
            crease_angle_deg: self.crease_angle_deg,
            variant_tolerance: self.variant_tolerance,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::testing::{one_problem, parse};

    #[test]
    fn remesh_ranges() {
        assert_eq!(one_problem("[remesh]\nlevel = 7\n"), "remesh.level: 7 is out of range (1 to 5)");
        assert_eq!(one_problem("[remesh]\nlevel = 0\n"), "remesh.level: 0 is out of range (1 to 5)");
        assert_eq!(one_problem("[remesh]\nbase_faces = 3\n"), "remesh.base_faces: 3 must be at least 4");
        assert_eq!(one_problem("[remesh]\ncrease_angle_deg = 0\n"), "remesh.crease_angle_deg: 0 must be in (0, 180]");
        assert_eq!(
            one_problem("[remesh]\ncrease_angle_deg = 181.5\n"),
            "remesh.crease_angle_deg: 181.5 must be in (0, 180]"
        );
        assert!(parse("[remesh]\ncrease_angle_deg = 180\nlevel = 5\nbase_faces = 4\n").is_ok());
        assert_eq!(
            one_problem("[remesh]\nvariant_tolerance = -0.1\n"),
            "remesh.variant_tolerance: -0.1 must be in (0, 1]"
        );
        assert_eq!(
            one_problem("[remesh]\nvariant_tolerance = nan\n"),
            "remesh.variant_tolerance: NaN must be in (0, 1]"
        );
    }

    #[test]
    fn remesh_flags_are_checked_like_the_config() {
        // The same function checks the file's keys and the flags, with the
        // same words.
        assert!(check_remesh(4, 100, 80.0, RemeshNames::FLAGS).is_empty());
        assert!(check_remesh(5, 4, 180.0, RemeshNames::FLAGS).is_empty());
        let flags: Vec<String> =
            check_remesh(0, 3, f64::NAN, RemeshNames::FLAGS).iter().map(|p| p.to_string()).collect();
        assert_eq!(
            flags,
            [
                "--level: 0 is out of range (1 to 5)",
                "--base-faces: 3 must be at least 4",
                "--crease-angle: NaN must be in (0, 180]",
            ]
        );
        let neg = check_remesh(4, 100, -5.0, RemeshNames::FLAGS);
        assert_eq!(neg.iter().map(|p| p.to_string()).collect::<Vec<_>>(), ["--crease-angle: -5 must be in (0, 180]"]);
        for (text, value) in [("nan", f64::NAN), ("-5", -5.0), ("0", 0.0), ("181.5", 181.5)] {
            let file = one_problem(&format!("[remesh]\ncrease_angle_deg = {text}\n"));
            let flag = check_remesh(4, 100, value, RemeshNames::FLAGS);
            assert_eq!(file.strip_prefix("remesh.crease_angle_deg: "), Some(flag[0].message.as_str()), "{text}");
        }
    }
}
