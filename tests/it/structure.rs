//! The layering docs/architecture.md states, read from the sources: no file of src/
//! imports a file that imports it back, nothing below src/cli imports the CLI, and the
//! tape imports nothing from the ops. A file "imports" another when one of its `use`
//! paths, or a `crate::…`/`super::…` path anywhere in its code, names an item of that
//! file (its tests left out).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// src/-relative file → its text, without its `#[cfg(test)] mod tests` part.
fn sources(root: &Path) -> BTreeMap<String, String> {
    let mut files = Vec::new();
    super::common::rust_files(root, &mut files);
    let mut out = BTreeMap::new();
    for path in files.into_iter().filter(|p| p.file_name().unwrap() != "tests.rs") {
        let text = std::fs::read_to_string(&path).unwrap();
        let code = text.split("#[cfg(test)]\nmod tests").next().unwrap().to_string();
        out.insert(path.strip_prefix(root).unwrap().to_string_lossy().replace('\\', "/"), code);
    }
    out
}

/// A file's module path: `audit/counterfactual/figures.rs` → [audit, counterfactual, figures].
fn module_of(file: &str) -> Vec<String> {
    let mut parts: Vec<String> = file.trim_end_matches(".rs").split('/').map(String::from).collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        parts.pop();
    }
    parts
}

/// `a::{b, c::{d, e}}` → a::b, a::c::d, a::c::e.
fn expand(tree: &str) -> Vec<String> {
    let tree: String = tree.chars().filter(|c| !c.is_whitespace()).collect();
    let Some(open) = tree.find('{') else { return vec![tree] };
    let (prefix, inner) = (&tree[..open], &tree[open + 1..tree.rfind('}').unwrap()]);
    let (mut parts, mut depth, mut start) = (Vec::new(), 0, 0);
    for (i, c) in inner.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                parts.push(&inner[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    parts.push(&inner[start..]);
    parts.into_iter().filter(|p| !p.is_empty()).flat_map(expand).map(|p| format!("{prefix}{p}")).collect()
}

/// Every path a file's code names: its `use` trees expanded, and each `crate::`/`super::`
/// path written inline.
fn paths_in(code: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line_start in code.match_indices('\n').map(|(i, _)| i + 1).chain([0]) {
        let rest = code[line_start..].trim_start_matches(' ');
        let rest = rest.strip_prefix("pub(crate) ").or(rest.strip_prefix("pub(super) ")).unwrap_or(rest);
        let rest = rest.strip_prefix("pub ").unwrap_or(rest);
        if let Some(tree) = rest.strip_prefix("use ") {
            out.extend(expand(&tree[..tree.find(';').unwrap_or(tree.len())]));
        }
    }
    for head in ["crate::", "super::"] {
        for (i, _) in code.match_indices(head) {
            let before = code[..i].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let end =
                code[i..].find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':')).map_or(code.len(), |e| i + e);
            out.push(code[i..end].trim_end_matches(':').to_string());
        }
    }
    out
}

/// (importer, imported) for every pair of distinct files where the first names an item
/// of the second.
fn imports(files: &BTreeMap<String, String>) -> BTreeSet<(String, String)> {
    let modules: BTreeMap<Vec<String>, &String> = files.keys().map(|f| (module_of(f), f)).collect();
    let resolve = |path: &[String]| (1..=path.len()).rev().find_map(|k| modules.get(&path[..k]).copied());
    let mut edges = BTreeSet::new();
    for (file, code) in files {
        let me = module_of(file);
        let children: BTreeSet<String> = code
            .lines()
            .filter_map(|l| {
                l.trim().trim_start_matches("pub ").strip_prefix("mod ")?.strip_suffix(';').map(String::from)
            })
            .collect();
        for p in paths_in(code) {
            let segs: Vec<String> = p.split(" as ").next().unwrap().split("::").map(String::from).collect();
            let path: Vec<String> = match segs[0].as_str() {
                "crate" => segs[1..].to_vec(),
                "self" => [me.clone(), segs[1..].to_vec()].concat(),
                "super" => {
                    let ups = segs.iter().take_while(|s| *s == "super").count();
                    [me[..me.len().saturating_sub(ups)].to_vec(), segs[ups..].to_vec()].concat()
                }
                s if children.contains(s) => [me.clone(), segs].concat(),
                _ => continue,
            };
            if let Some(target) = resolve(&path) {
                if target != file {
                    edges.insert((file.clone(), target.clone()));
                }
            }
        }
    }
    edges
}

fn two_way(edges: &BTreeSet<(String, String)>) -> Vec<String> {
    edges
        .iter()
        .filter(|(a, b)| a < b && edges.contains(&(b.clone(), a.clone())))
        .map(|(a, b)| format!("{a} <-> {b}"))
        .collect()
}

#[test]
fn the_checker_finds_a_planted_two_way_import_and_passes_one_way_ones() {
    let files: BTreeMap<String, String> = [
        ("audit/mod.rs", "mod road;\nmod verdict;\npub use road::RoadFigures;\n"),
        ("audit/road.rs", "use super::verdict::{GAP_BAR,\n    PARTLY_GAP_BAR};\npub struct RoadFigures;\n"),
        ("audit/verdict.rs", "pub const GAP_BAR: f64 = 0.3;\nfn f() { let _ = crate::audit::road::RoadFigures; }\n"),
        ("eval/stats.rs", "pub fn spearman() {}\n"),
        ("eval/report.rs", "use crate::eval::stats::spearman;\n"),
    ]
    .into_iter()
    .map(|(f, c)| (f.to_string(), c.to_string()))
    .collect();
    let edges = imports(&files);
    assert_eq!(two_way(&edges), ["audit/road.rs <-> audit/verdict.rs"], "{edges:?}");
    assert!(edges.contains(&("eval/report.rs".into(), "eval/stats.rs".into())));
    assert!(edges.contains(&("audit/mod.rs".into(), "audit/road.rs".into())));
}

#[test]
fn no_file_imports_one_that_imports_it_back() {
    let files = sources(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    let edges = imports(&files);
    assert!(edges.len() > 300, "the checker reads the sources: only {} imports found", edges.len());
    let cycles = two_way(&edges);
    assert!(cycles.is_empty(), "files that import each other: {cycles:?}");
    let upward: Vec<_> =
        edges.iter().filter(|(a, b)| b.starts_with("cli/") && !a.starts_with("cli/") && a != "main.rs").collect();
    assert!(upward.is_empty(), "below the CLI, importing it: {upward:?}");
    let tape_ops: Vec<_> = edges.iter().filter(|(a, b)| a.starts_with("tape/") && b.starts_with("ops/")).collect();
    assert!(tape_ops.is_empty(), "the tape imports the ops: {tape_ops:?}");
}

/// name → version of every package a Cargo.lock pins.
fn locked(path: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for block in text.split("[[package]]").skip(1) {
        let field = |key: &str| {
            block
                .lines()
                .find_map(|l| l.strip_prefix(key))
                .map(|v| v.trim_matches(|c| c == ' ' || c == '"' || c == '=').to_string())
        };
        if let (Some(name), Some(version)) = (field("name"), field("version")) {
            out.entry(name).or_default().insert(version);
        }
    }
    out
}

/// The Python package builds the engine from this tree, and every crate the two share
/// must be the version the engine is tested with (a JPEG decoder a patch release apart
/// decodes other pixels, and the explanations differ): it is a member of the engine's
/// workspace, so one lockfile pins both, and it has none of its own that could drift.
#[test]
fn the_python_bindings_build_against_the_engines_own_versions() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let members = manifest.lines().find(|l| l.starts_with("members")).unwrap_or_default();
    assert!(members.contains("\"bindings/python\""), "bindings/python is not a workspace member: {members}");
    let default = manifest.lines().find(|l| l.starts_with("default-members")).unwrap_or_default();
    assert!(
        !default.contains("bindings"),
        "the bindings are a default member (cargo test would need Python): {default}"
    );
    let own = root.join("bindings/python/Cargo.lock");
    assert!(!own.exists(), "{} would pin versions of its own", own.display());
    let engine = locked(&root.join("Cargo.lock"));
    assert!(
        engine.len() > 100 && engine.contains_key("pyo3"),
        "the engine's lockfile does not pin the bindings' crates"
    );
}

/// The MPI binary is a crate of its own (mpi/), a member of the workspace but not a
/// default one (`cargo build` and `cargo test` never need an MPI library), and the ria
/// package has no feature that would compile its library a second time for it.
#[test]
fn the_mpi_binary_is_a_member_of_its_own_and_ria_has_no_mpi_feature() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).unwrap();
    let line = |key: &str| manifest.lines().find(|l| l.starts_with(key)).unwrap_or_default().to_string();
    assert!(line("members").contains("\"mpi\""), "mpi/ is not a workspace member: {}", line("members"));
    assert!(!line("default-members").contains("mpi"), "mpi/ is a default member: {}", line("default-members"));
    assert!(!manifest.contains("[features]"), "the ria package has features: an MPI one would compile ria twice");
    let mpi = std::fs::read_to_string(root.join("mpi/Cargo.toml")).unwrap();
    assert!(mpi.contains("name = \"ria-mpi\"") && mpi.contains("mpi = "), "mpi/Cargo.toml: {mpi}");
}
