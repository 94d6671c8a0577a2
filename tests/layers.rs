//! The library's layers run one way: a module imports only modules below
//! it, and no two files of one module import each other, directly or round
//! a longer loop. Reads the sources (`src/`), so a new upward `use` fails
//! here, naming the file and the line, before a reviewer has to spot it.
//!
//! What counts as an import: every `crate::a::b` path in code (not in
//! comments), including the items of a `crate::{a, b::c}` group, and every
//! `super::x` path, resolved to the file it names. Test modules count too:
//! a test that needs a higher layer belongs in `tests/`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The library's top-level modules, lowest first. A module may import the
/// modules before it in this list and never one after it.
const LAYERS: &[&str] = &[
    "mesh",
    "semireg",
    "model",
    "gallop",
    "analysis",
    "component",
    "source",
    "config",
    "store",
    "decisions",
    "cluster",
    "api",
    "daemon",
];

/// A module path inside the crate, e.g. `["model", "engine"]`.
type ModPath = Vec<String>;

/// One source file: its module path and its code lines (comments removed).
struct Source {
    path: PathBuf,
    module: ModPath,
    lines: Vec<String>,
}

fn sources(src: &Path) -> Vec<Source> {
    let mut out = Vec::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = p.strip_prefix(src).unwrap();
            let mut module: ModPath = rel.iter().map(|c| c.to_string_lossy().into_owned()).collect();
            let last = module.pop().unwrap();
            let stem = last.trim_end_matches(".rs");
            if stem != "mod" && stem != "lib" && stem != "main" {
                module.push(stem.to_string());
            }
            if module.is_empty() {
                // lib.rs and main.rs declare the layers; they are the top.
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            let lines = text.lines().map(strip_comment).collect();
            out.push(Source { path: p, module, lines });
        }
    }
    out.sort_by(|a, b| a.path.cmp(&b.path));
    out
}

/// The line without a `//` comment (a `//` inside a string literal is rare
/// enough in this code base not to matter: it could only hide an import).
fn strip_comment(line: &str) -> String {
    let mut in_str = false;
    let b = line.as_bytes();
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'"' if i == 0 || b[i - 1] != b'\\' => in_str = !in_str,
            b'/' if !in_str && b.get(i + 1) == Some(&b'/') => return line[..i].to_string(),
            _ => {}
        }
        i += 1;
    }
    line.to_string()
}

fn ident_at(s: &str) -> &str {
    let end = s.find(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).unwrap_or(s.len());
    &s[..end]
}

/// The module paths (as many segments as are spelled out) that `text`
/// reaches through `crate::`, with `{…}` groups expanded one level.
fn crate_paths(text: &str) -> Vec<ModPath> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("crate::") {
        let before = rest[..at].chars().last();
        rest = &rest[at + "crate::".len()..];
        if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$') {
            continue;
        }
        out.extend(path_items(rest));
    }
    out
}

/// The paths at the start of `s`: `a::b::c` or `{a::b, c}` (one level).
fn path_items(s: &str) -> Vec<ModPath> {
    if let Some(group) = s.strip_prefix('{') {
        let mut depth = 0;
        let mut end = group.len();
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => {
                    end = i;
                    break;
                }
                '}' => depth -= 1,
                _ => {}
            }
        }
        let mut items = Vec::new();
        let mut depth = 0;
        let mut start = 0;
        let inner = &group[..end];
        for (i, c) in inner.char_indices() {
            match c {
                '{' => depth += 1,
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    items.push(&inner[start..i]);
                    start = i + 1;
                }
                _ => {}
            }
        }
        items.push(&inner[start..]);
        return items.iter().map(|i| segments(i.trim())).filter(|p| !p.is_empty()).collect();
    }
    vec![segments(s)].into_iter().filter(|p| !p.is_empty()).collect()
}

fn segments(mut s: &str) -> ModPath {
    let mut out = Vec::new();
    loop {
        let id = ident_at(s);
        if id.is_empty() {
            break;
        }
        out.push(id.to_string());
        match s[id.len()..].strip_prefix("::") {
            Some(r) if r.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_') => s = r,
            _ => break,
        }
    }
    out
}

/// The paths of the `super::…` chain at the start of `text`, resolved
/// against `module` (the module the code is in; `super` of a file `a/b.rs`
/// is `a`).
fn super_paths(text: &str, module: &ModPath) -> Vec<ModPath> {
    let mut up = 0;
    let mut t = text;
    while let Some(r) = t.strip_prefix("super::") {
        up += 1;
        t = r;
    }
    if up == 0 || up > module.len() {
        return Vec::new();
    }
    let base = &module[..module.len() - up];
    path_items(t)
        .into_iter()
        .map(|p| {
            let mut full = base.to_vec();
            full.extend(p);
            full
        })
        .collect()
}

/// Every import of every file: (file, line number, module path reached).
fn imports(files: &[Source]) -> Vec<(usize, usize, ModPath)> {
    let mut out = Vec::new();
    for (f, s) in files.iter().enumerate() {
        // `use` lists span lines: join them so groups are seen whole, and
        // remember where each line starts to report the line.
        let mut joined = String::new();
        let mut starts = Vec::new();
        for l in &s.lines {
            starts.push(joined.len());
            joined.push_str(l);
            joined.push('\n');
        }
        let line_of = |offset: usize| starts.partition_point(|&st| st <= offset);
        let mut pos = 0;
        while let Some(at) = joined[pos..].find("crate::").map(|a| a + pos) {
            for p in crate_paths(&joined[at..at + "crate::".len() + span(&joined[at + 7..])]) {
                out.push((f, line_of(at), p));
            }
            pos = at + 7;
        }
        let inline = inline_modules(&joined);
        let mut pos = 0;
        while let Some(at) = joined[pos..].find("super::").map(|a| a + pos) {
            let prev = joined[..at].chars().last();
            if prev.is_none_or(|c| c != ':') {
                let end = at + 7 + span(&joined[at + 7..]);
                // `super` inside `mod tests { .. }` is the file's module.
                let mut module = s.module.clone();
                let depth = inline.iter().filter(|(open, close)| *open < at && at < *close).count();
                module.extend((0..depth).map(|_| "<inline>".to_string()));
                for p in super_paths(&joined[at..end], &module) {
                    out.push((f, line_of(at), p));
                }
            }
            pos = at + 7;
        }
    }
    out
}

/// The byte ranges of the inline modules (`mod name { .. }`) of a file's
/// code, found by matching braces outside string and char literals.
fn inline_modules(code: &str) -> Vec<(usize, usize)> {
    let b = code.as_bytes();
    let mut stack: Vec<Option<usize>> = Vec::new();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            // Raw strings: r"..", r#".."#, with as many #s as opened.
            b'r' if matches!(b.get(i + 1), Some(b'"' | b'#')) && (i == 0 || !is_ident(b[i - 1])) => {
                let hashes = b[i + 1..].iter().take_while(|&&c| c == b'#').count();
                if b.get(i + 1 + hashes) == Some(&b'"') {
                    let close: Vec<u8> = std::iter::once(b'"').chain(std::iter::repeat_n(b'#', hashes)).collect();
                    let start = i + 2 + hashes;
                    i = b[start..]
                        .windows(close.len())
                        .position(|w| w == close)
                        .map_or(b.len(), |p| start + p + close.len() - 1);
                }
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
            }
            b'\'' if b.get(i + 2) == Some(&b'\'') => i += 2,
            b'\'' if b.get(i + 1) == Some(&b'\\') && b.get(i + 3) == Some(&b'\'') => i += 3,
            b'{' => {
                let head = code[..i].trim_end();
                let name_start = head.rfind(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).map_or(0, |p| p + 1);
                let is_mod = head[..name_start].trim_end().ends_with("mod")
                    && head[..name_start].trim_end().len() >= 3
                    && !head[..name_start].trim_end()[..head[..name_start].trim_end().len() - 3]
                        .ends_with(|c: char| c.is_ascii_alphanumeric() || c == '_');
                stack.push(is_mod.then_some(i));
            }
            b'}' => {
                if let Some(Some(open)) = stack.pop() {
                    out.push((open, i));
                }
            }
            _ => {}
        }
        i += 1;
    }
    // A brace in a literal this scan misreads leaves a module open: it then
    // runs to the end of the file, where test modules sit anyway.
    out.extend(stack.into_iter().flatten().map(|open| (open, b.len())));
    out
}

fn is_ident(c: u8) -> bool {
    c.is_ascii_alphanumeric() || c == b'_'
}

/// The length of the path (with one brace group) at the start of `s`.
fn span(s: &str) -> usize {
    let mut depth = 0;
    for (i, c) in s.char_indices() {
        match c {
            '{' => depth += 1,
            '}' if depth == 1 => return i + 1,
            '}' => depth -= 1,
            c if depth == 0 && !(c.is_ascii_alphanumeric() || c == '_' || c == ':' || c == '*') => return i,
            _ => {}
        }
    }
    s.len()
}

fn src_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// Whether `src/` is the library's (the binary's own modules, if any, sit
/// under `src/cli/` and are above every layer).
fn library(files: Vec<Source>) -> Vec<Source> {
    files.into_iter().filter(|s| LAYERS.contains(&s.module[0].as_str())).collect()
}

#[test]
fn every_library_module_has_a_layer() {
    let lib = std::fs::read_to_string(src_dir().join("lib.rs")).unwrap();
    let declared: Vec<&str> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod ").or_else(|| l.trim().strip_prefix("mod ")))
        .map(|l| l.trim_end_matches(';'))
        .collect();
    let missing: Vec<&&str> = declared.iter().filter(|m| !LAYERS.contains(m)).collect();
    assert!(missing.is_empty(), "modules of lib.rs without a place in LAYERS (tests/layers.rs): {missing:?}");
}

#[test]
fn no_module_imports_a_higher_layer() {
    let files = library(sources(&src_dir()));
    let rank = |m: &str| LAYERS.iter().position(|l| *l == m);
    let mut bad = Vec::new();
    for (f, line, path) in imports(&files) {
        let from = &files[f].module[0];
        let to = &path[0];
        if let (Some(a), Some(b)) = (rank(from), rank(to)) {
            if b > a {
                bad.push(format!("{}:{line}: {from} imports {}", files[f].path.display(), path.join("::")));
            }
        } else if rank(to).is_none() && !is_item(to) {
            bad.push(format!(
                "{}:{line}: {from} imports {} (not a library layer)",
                files[f].path.display(),
                path.join("::")
            ));
        }
    }
    assert!(bad.is_empty(), "imports that climb a layer (order: {}):\n{}", LAYERS.join(" < "), bad.join("\n"));
}

/// Items lib.rs itself defines (macros, re-exports) are not modules.
fn is_item(name: &str) -> bool {
    name.starts_with(|c: char| c.is_ascii_uppercase())
}

#[test]
fn no_two_files_of_a_module_import_each_other() {
    let files = library(sources(&src_dir()));
    let known: BTreeSet<&ModPath> = files.iter().map(|s| &s.module).collect();
    // Edges between sibling files: a -> b when a file under parent/a
    // reaches parent/b (children of a sibling count as the sibling).
    let mut edges: BTreeMap<ModPath, BTreeSet<ModPath>> = BTreeMap::new();
    let mut witness: BTreeMap<(ModPath, ModPath), String> = BTreeMap::new();
    for (f, line, path) in imports(&files) {
        let from = &files[f].module;
        for depth in 1..from.len().min(path.len()) {
            if from[..depth] != path[..depth] {
                break;
            }
            let (a, b) = (from[..=depth].to_vec(), path[..=depth].to_vec());
            if a != b && known.contains(&b) {
                witness.entry((a.clone(), b.clone())).or_insert_with(|| format!("{}:{line}", files[f].path.display()));
                edges.entry(a).or_default().insert(b);
            }
        }
    }
    // A cycle is an edge a -> b with a path back from b to a.
    let reaches = |from: &ModPath, to: &ModPath| -> bool {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.clone()];
        while let Some(n) = stack.pop() {
            if &n == to {
                return true;
            }
            if seen.insert(n.clone()) {
                stack.extend(edges.get(&n).into_iter().flatten().cloned());
            }
        }
        false
    };
    let mut cycles = Vec::new();
    for (a, bs) in &edges {
        for b in bs {
            if a < b && reaches(b, a) {
                cycles.push(format!(
                    "{} <-> {} ({} and back)",
                    a.join("::"),
                    b.join("::"),
                    witness[&(a.clone(), b.clone())]
                ));
            }
        }
    }
    assert!(cycles.is_empty(), "import cycles between the files of one module:\n{}", cycles.join("\n"));
}

#[test]
fn the_reader_finds_imports_in_groups_and_through_super() {
    assert_eq!(
        crate_paths("use crate::{mesh::io, semireg::{a, b}};"),
        vec![vec!["mesh".to_string(), "io".to_string()], vec!["semireg".to_string()]]
    );
    assert_eq!(crate_paths("let x = my_crate::mesh::f();"), Vec::<ModPath>::new());
    let m: ModPath = vec!["model".into(), "engine".into()];
    assert_eq!(
        super_paths("super::train::PatchData;", &m),
        vec![vec!["model".to_string(), "train".to_string(), "PatchData".to_string()]]
    );
    assert_eq!(super_paths("super::super::mesh::X;", &m), vec![vec!["mesh".to_string(), "X".to_string()]]);
    assert_eq!(strip_comment("let a = 1; // crate::daemon"), "let a = 1; ");
    let code = "fn f() { \"{\" }\nmod tests {\n use super::*;\n}\n";
    let inline = inline_modules(code);
    assert_eq!(inline.len(), 1);
    assert_eq!(&code[inline[0].0..=inline[0].1], "{\n use super::*;\n}");
    let raw = "const A: &str = r#\"say \"{\"\"#;\nmod t {\n}\n";
    assert_eq!(inline_modules(raw).len(), 1);
}
