//! Why a configuration cannot be used: the file cannot be read, its text has
//! the wrong shape (located by line and column, with the line quoted), or
//! its values are invalid (every [`Problem`], each named by its key).

use super::ConfigFile;
use std::fmt;
use std::path::PathBuf;

/// Why a configuration cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    // `cause`, not `source`: the message already includes it, and a source
    // would be printed a second time by error chains (`{:#}`).
    #[error("{}: {cause}", path.display())]
    Io {
        /// The configuration file asked for.
        path: PathBuf,
        /// What the file system said.
        cause: std::io::Error,
    },
    /// The text is not TOML, or does not have the configuration's shape
    /// (unknown key, wrong type, unknown choice).
    #[error("{}", parse_message(origin, *line, *column, message, excerpt))]
    Parse {
        /// The file (or other origin) of the text.
        origin: String,
        /// 1-based line of the offending text (0 if unknown).
        line: usize,
        /// 1-based column, in characters (0 if unknown).
        column: usize,
        /// What is wrong, as the TOML reader says it (names the key).
        message: String,
        /// The offending source line with a caret under the span (empty if
        /// unknown).
        excerpt: String,
    },
    /// The values are out of range or contradict each other.
    #[error("{origin}: invalid configuration ({} {}):\n{}", problems.len(), plural(problems.len(), "error"), lines(problems))]
    Invalid {
        /// The file (or other origin) of the configuration.
        origin: String,
        /// Every problem found, in file order.
        problems: Vec<Problem>,
    },
}

/// One invalid value: its key's full dotted path and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Dotted path of the key, e.g. `remesh.level`, `webhooks[1].url`.
    pub key: String,
    /// What is wrong, starting with the value where that helps.
    pub message: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

fn parse_message(origin: &str, line: usize, column: usize, message: &str, excerpt: &str) -> String {
    let mut s = if line > 0 { format!("{origin}:{line}:{column}: {message}") } else { format!("{origin}: {message}") };
    if !excerpt.is_empty() {
        s.push('\n');
        s.push_str(excerpt);
    }
    s
}

fn plural(n: usize, word: &str) -> String {
    if n == 1 {
        word.to_string()
    } else {
        format!("{word}s")
    }
}

fn lines(problems: &[Problem]) -> String {
    problems.iter().map(|p| format!("  {p}")).collect::<Vec<_>>().join("\n")
}

/// Stage 1: TOML text to the file's tables, with a shape error located in
/// the text.
pub(super) fn parse_file(text: &str, origin: &str) -> Result<ConfigFile, ConfigError> {
    toml::from_str::<ConfigFile>(text).map_err(|e| {
        let (line, column, excerpt) = match e.span() {
            Some(span) => locate(text, span),
            None => (0, 0, String::new()),
        };
        ConfigError::Parse {
            origin: origin.to_string(),
            line,
            column,
            message: e.message().trim().to_string(),
            excerpt,
        }
    })
}

/// 1-based line and column (in characters) of `span.start`, and its line
/// with carets under the span.
fn locate(text: &str, span: std::ops::Range<usize>) -> (usize, usize, String) {
    let start = span.start.min(text.len());
    // Spans come from the reader and fall on character boundaries; stay
    // safe anyway by backing off to one.
    let start = (0..=start).rev().find(|&i| text.is_char_boundary(i)).unwrap_or(0);
    let line_start = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[start..].find('\n').map_or(text.len(), |i| start + i);
    let line_no = text[..start].matches('\n').count() + 1;
    let source = text[line_start..line_end].trim_end_matches('\r');
    let column = text[line_start..start].chars().count() + 1;
    let end = span.end.clamp(start, line_end);
    let width = text.get(start..end).map_or(1, |s| s.chars().count()).max(1);
    let gutter = " ".repeat(line_no.to_string().len());
    let excerpt =
        format!("{gutter} |\n{line_no} | {source}\n{gutter} | {}{}", " ".repeat(column - 1), "^".repeat(width));
    (line_no, column, excerpt)
}

#[cfg(test)]
mod tests {
    use super::locate;

    #[test]
    fn locate_handles_multibyte_text() {
        let (line, col, excerpt) = locate("# é\nkéy = 1\n", 5..9);
        assert_eq!((line, col), (2, 1));
        assert!(excerpt.contains("2 | kéy = 1\n  | ^^^"), "{excerpt}");
        // A span past the end does not panic.
        assert_eq!(locate("a", 10..12).0, 1);
    }
}
