//! Solver output on disk: where a run's timesteps are and how a
//! component's mesh is read from them. The one place that knows the
//! layouts; the watcher, the pipeline and `cosma analyze` ask it.
//!
//! Two layouts live side by side under a root, decided per run directory:
//!
//! - **Mesh files** ([`files`]): `<root>/<run>/<component>/<step>.{obj,ply,vtk}`,
//!   one file per component and timestep.
//! - **d3plot families** ([`d3plot`]): `<root>/<run>/d3plot`, `d3plot01`, …,
//!   as LS-DYNA writes them: one family per run holding the whole model,
//!   states appended while the solver runs. Each shell part (or configured
//!   group of parts, [`parts`]) is a component; a state is a timestep of
//!   every component. The run ends with the end mark in the family or
//!   LS-DYNA's termination line in `d3hsp` / `messag` ([`termination`]).
//!
//! - **Whole-model state files** ([`model_files`]): `<root>/<run>/<name><step>.vtk`,
//!   one legacy VTK file per state holding every part (OpenRadioss's
//!   `anim_to_vtk`), split into components by the part-id cell array.
//!
//! A run directory that holds a `d3plot` file is a d3plot run; its
//! sub-directories are not read as components.
//!
//! Which name is what (a timestep, a family member, a marker, a temporary
//! name, a file outside the layout and the line that says so) is one pure
//! rule, [`layout::classify`], that the watcher and [`files::scan`] share.

pub mod d3plot;
pub mod files;
pub mod layout;
pub mod model_files;
pub mod parts;

use crate::mesh::TriMesh;
use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

/// One component's shape in one state.
#[derive(Debug, Clone, PartialEq)]
pub struct ComponentState {
    /// The component's mesh with this state's coordinates.
    pub mesh: TriMesh,
    /// Simulation time of the state.
    pub time: f64,
    /// Share of the component's rest area whose shells are deleted in this
    /// state (0 when the family has no deletion flags).
    pub deleted_area: f64,
}

/// The name of a family's first member; later ones add a number.
pub const FAMILY_BASE: &str = "d3plot";

/// The member number of a d3plot family file name: `d3plot` is 0,
/// `d3plot01` 1, `d3plot100` 100; None for any other name (`d3plot.bak`,
/// `d3plotx`, `d3thdt`).
pub fn family_member(name: &str) -> Option<u32> {
    if !crate::mesh::io::d3plot::is_member_name(name, FAMILY_BASE) {
        return None;
    }
    let rest = &name[FAMILY_BASE.len()..];
    if rest.is_empty() {
        return Some(0);
    }
    rest.parse().ok()
}

/// The files LS-DYNA ends with a termination line.
pub const TERMINATION_FILES: [&str; 2] = ["d3hsp", "messag"];

/// How a solver run ended, as its log says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Termination {
    /// `N o r m a l    t e r m i n a t i o n`.
    Normal,
    /// `E r r o r   t e r m i n a t i o n`, with the last error line the
    /// log gives before it (escaped, at most [`MESSAGE_CHARS`] characters).
    Error(String),
}

/// Longest error message taken from a solver log: enough for LS-DYNA's
/// `*** Error 70021 (OTH+21)` line and its text, never a page of the file.
pub const MESSAGE_CHARS: usize = 160;

/// LS-DYNA spaces the letters of its termination lines.
const NORMAL: &str = "N o r m a l    t e r m i n a t i o n";
const ERROR: &str = "E r r o r   t e r m i n a t i o n";

/// How the run ended according to the tail of a solver log (`d3hsp`,
/// `messag`); None while it is still running. The last termination line
/// counts (a restarted run may have ended before).
pub fn termination(log: &[u8]) -> Option<Termination> {
    let text = String::from_utf8_lossy(log);
    let lines: Vec<&str> = text.lines().collect();
    let (at, normal) = lines.iter().enumerate().rev().find_map(|(i, l)| {
        let spaced = l.trim();
        if spaced.starts_with(NORMAL) {
            Some((i, true))
        } else if spaced.starts_with(ERROR) {
            Some((i, false))
        } else {
            None
        }
    })?;
    if normal {
        return Some(Termination::Normal);
    }
    // The error itself: the last "*** Error" line before the termination
    // line, with the message line after it when the code stands alone.
    let message = lines[..at]
        .iter()
        .rposition(|l| l.contains("*** Error") || l.contains("*** error"))
        .map(|i| {
            let mut m = lines[i].trim().to_string();
            if let Some(next) = lines.get(i + 1).map(|l| l.trim()).filter(|l| !l.is_empty() && i + 1 < at) {
                m.push(' ');
                m.push_str(next);
            }
            m
        })
        .unwrap_or_else(|| "the solver log gives no error line".to_string());
    Some(Termination::Error(excerpt(&message, MESSAGE_CHARS)))
}

/// At most `max` characters of `text`, control characters escaped, so a
/// message taken from a file never carries more of it than a line.
pub fn excerpt(text: &str, max: usize) -> String {
    crate::mesh::io::quote_at_most(text, max)
}

/// Longest failure message the daemon records or serves, in characters
/// after escaping. The parsers quote at most a short escaped excerpt of a
/// file ([`crate::mesh::io::quote`]); this bound holds whatever an error
/// says, while leaving room for cosma's own messages, which name paths.
pub const FAILURE_CHARS: usize = 1000;

/// `text` with control characters escaped, cut so that the result (the
/// escapes and a closing `…` included) is at most `max` characters: unlike
/// [`excerpt`], which counts the characters taken, this bounds what is
/// shown.
pub fn bounded(text: &str, max: usize) -> String {
    let mut out = String::new();
    let mut len = 0;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        let piece: String = if c.is_control() { c.escape_default().collect() } else { c.into() };
        let n = piece.chars().count();
        // Room for the ellipsis, unless this is the last character.
        if len + n + usize::from(chars.peek().is_some()) > max {
            if max > 0 {
                out.push('…');
            }
            break;
        }
        out.push_str(&piece);
        len += n;
    }
    out
}

/// How much of a log's end is read: LS-DYNA writes its termination
/// summary (timing table, error) in the last few kilobytes.
const LOG_TAIL: u64 = 64 * 1024;

/// How the run in `run_dir` ended, from the tails of its `d3hsp` and
/// `messag` files: an error termination in either wins. None while
/// neither says (or neither exists yet).
pub fn read_termination(run_dir: &Path) -> Option<Termination> {
    let mut found = None;
    for name in TERMINATION_FILES {
        let Ok(mut f) = std::fs::File::open(run_dir.join(name)) else { continue };
        let len = f.metadata().map(|m| m.len()).unwrap_or(0);
        if f.seek(SeekFrom::Start(len.saturating_sub(LOG_TAIL))).is_err() {
            continue;
        }
        let mut tail = Vec::new();
        if f.take(LOG_TAIL).read_to_end(&mut tail).is_err() {
            continue;
        }
        match termination(&tail) {
            Some(e @ Termination::Error(_)) => return Some(e),
            Some(Termination::Normal) => found = Some(Termination::Normal),
            None => {}
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn family_members_are_d3plot_and_numbered_names() {
        assert_eq!(family_member("d3plot"), Some(0));
        assert_eq!(family_member("d3plot01"), Some(1));
        assert_eq!(family_member("d3plot22"), Some(22));
        assert_eq!(family_member("d3plot100"), Some(100));
        for other in ["d3plot1", "d3plot.bak", "d3plotx", "d3thdt", "xd3plot", "d3plot01.tmp", "D3PLOT"] {
            assert_eq!(family_member(other), None, "{other}");
        }
    }

    #[test]
    fn normal_termination_is_found_in_the_tail() {
        let log = b" t 1.0000E+02 dt 1.00E-03 write d3plot file\n\n N o r m a l    t e r m i n a t i o n   12/21/26 17:05:11\n";
        assert_eq!(termination(log), Some(Termination::Normal));
        assert_eq!(termination(b" t 1.0000E+02 dt 1.00E-03 write d3plot file\n"), None);
        assert_eq!(termination(b""), None);
    }

    #[test]
    fn error_termination_carries_the_error_line() {
        let log = b"  *** Error 70021 (OTH+21)\n      negative volume in solid element 12\n\n E r r o r   t e r m i n a t i o n   12/21/26\n";
        assert_eq!(
            termination(log),
            Some(Termination::Error("*** Error 70021 (OTH+21) negative volume in solid element 12".into()))
        );
        let bare = b" E r r o r   t e r m i n a t i o n\n";
        assert_eq!(termination(bare), Some(Termination::Error("the solver log gives no error line".into())));
    }

    #[test]
    fn the_last_termination_line_counts() {
        let log = b" E r r o r   t e r m i n a t i o n\n restart\n N o r m a l    t e r m i n a t i o n\n";
        assert_eq!(termination(log), Some(Termination::Normal));
    }

    #[test]
    fn excerpts_are_short_and_escaped() {
        assert_eq!(excerpt("a\u{1b}[31mb", 20), "a\\u{1b}[31mb");
        assert_eq!(excerpt("abcdef", 3), "abc…");
    }

    #[test]
    fn bounded_messages_count_their_escapes() {
        assert_eq!(bounded("short", 200), "short");
        assert_eq!(bounded("a\nb", 200), "a\\nb");
        let long = "\u{1b}".repeat(100);
        let b = bounded(&long, 20);
        assert!(b.chars().count() <= 20 && b.ends_with('…') && !b.contains('\u{1b}'), "{b}");
        assert_eq!(bounded("abcdef", 6), "abcdef");
        assert_eq!(bounded("abcdefg", 6), "abcde…");
    }

    #[test]
    fn termination_is_read_from_either_log() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(read_termination(dir.path()), None);
        std::fs::write(dir.path().join("d3hsp"), " N o r m a l    t e r m i n a t i o n\n").unwrap();
        assert_eq!(read_termination(dir.path()), Some(Termination::Normal));
        std::fs::write(dir.path().join("messag"), " *** Error 1\n E r r o r   t e r m i n a t i o n\n").unwrap();
        assert_eq!(read_termination(dir.path()), Some(Termination::Error("*** Error 1".into())));
    }
}
