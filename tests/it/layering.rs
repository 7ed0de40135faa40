//! The architecture, checked: which crate may depend on which (from `cargo metadata`),
//! which external crates only some may use, and no import circle between the modules
//! of any crate. ARCHITECTURE.md draws the same layers.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Every workspace crate and the workspace crates it may use as a normal
/// dependency (dev-dependencies are free: tests may reach across layers).
const ALLOWED: &[(&str, &[&str])] = &[
    ("crosswatch-assign", &[]),
    ("crosswatch-schema", &[]),
    ("crosswatch-geometry", &[]),
    ("crosswatch-store", &["crosswatch-schema"]),
    (
        "crosswatch-ingest",
        &["crosswatch-schema", "crosswatch-assign"],
    ),
    (
        "crosswatch-query",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
        ],
    ),
    (
        "crosswatch-fusion",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-assign",
        ],
    ),
    (
        "crosswatch-eval",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-assign",
            "crosswatch-fusion",
        ],
    ),
    (
        "crosswatch-synth",
        &["crosswatch-schema", "crosswatch-geometry"],
    ),
    (
        "crosswatch-report",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
            "crosswatch-query",
        ],
    ),
    (
        "crosswatch-orchestrate",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
            "crosswatch-ingest",
            "crosswatch-query",
            "crosswatch-fusion",
            "crosswatch-eval",
        ],
    ),
    (
        "crosswatch-serve",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
            "crosswatch-query",
            "crosswatch-report",
        ],
    ),
    (
        "crosswatch-bench",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
            "crosswatch-ingest",
            "crosswatch-query",
            "crosswatch-fusion",
            "crosswatch-eval",
            "crosswatch-synth",
            "crosswatch-orchestrate",
        ],
    ),
    (
        "crosswatch",
        &[
            "crosswatch-schema",
            "crosswatch-geometry",
            "crosswatch-store",
            "crosswatch-ingest",
            "crosswatch-query",
            "crosswatch-fusion",
            "crosswatch-eval",
            "crosswatch-synth",
            "crosswatch-report",
            "crosswatch-orchestrate",
            "crosswatch-serve",
        ],
    ),
];

/// External crates only some workspace crates may use as a normal dependency, and why.
const RESTRICTED: &[(&str, &[&str], &str)] = &[
    (
        "rusqlite",
        &["crosswatch-store"],
        "only the store speaks SQL to the log",
    ),
    (
        "opencv",
        &["crosswatch-ingest", "crosswatch-synth", "crosswatch-report"],
        "query, fusion and the store never decode or draw video",
    ),
    (
        "ort",
        &["crosswatch-ingest"],
        "only ingest runs the detector",
    ),
    (
        "anyhow",
        &["crosswatch", "crosswatch-bench"],
        "library crates have one thiserror enum each",
    ),
    (
        "indicatif",
        &["crosswatch", "crosswatch-bench"],
        "libraries report progress through a trait; binaries draw it",
    ),
    (
        "axum",
        &["crosswatch-serve"],
        "only the dashboard speaks HTTP",
    ),
    (
        "clap",
        &["crosswatch", "crosswatch-bench"],
        "only binaries parse arguments",
    ),
];

fn workspace_root() -> PathBuf {
    PathBuf::from(
        std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo and nextest set CARGO_MANIFEST_DIR"),
    )
}

fn metadata() -> serde_json::Value {
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(workspace_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata prints JSON")
}

/// (package, its normal dependencies' names) of every workspace member.
fn normal_dependencies(metadata: &serde_json::Value) -> BTreeMap<String, BTreeSet<String>> {
    let mut out = BTreeMap::new();
    for package in metadata["packages"].as_array().expect("packages") {
        let deps = package["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter(|d| d["kind"].is_null()) // normal: not "dev" nor "build"
            .map(|d| d["name"].as_str().expect("a name").to_owned())
            .collect();
        out.insert(package["name"].as_str().expect("a name").to_owned(), deps);
    }
    out
}

/// Every dependency that breaks the rules, as a sentence.
fn violations(deps: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut out = Vec::new();
    for (package, uses) in deps {
        let Some(may) = allowed.get(package.as_str()) else {
            out.push(format!(
                "{package} is a workspace crate the layering rules do not know: add it to ALLOWED (and to ARCHITECTURE.md)"
            ));
            continue;
        };
        for dep in uses {
            if dep.starts_with("crosswatch") && !may.contains(&dep.as_str()) {
                out.push(format!("{package} → {dep} is a forbidden edge"));
            }
            if let Some((_, who, why)) = RESTRICTED.iter().find(|(name, ..)| name == dep)
                && !who.contains(&package.as_str())
            {
                out.push(format!("{package} → {dep}: {why}"));
            }
        }
    }
    out
}

#[test]
fn crate_dependencies_follow_the_layers() {
    let deps = normal_dependencies(&metadata());
    assert!(
        deps.len() >= ALLOWED.len(),
        "cargo metadata lists the workspace: {:?}",
        deps.keys()
    );
    let found = violations(&deps);
    assert!(found.is_empty(), "layering broken:\n{}", found.join("\n"));
}

#[test]
fn the_layering_check_catches_a_forbidden_edge() {
    let mut deps = normal_dependencies(&metadata());
    assert!(violations(&deps).is_empty());
    deps.get_mut("crosswatch-ingest")
        .expect("ingest is a member")
        .insert("crosswatch-eval".into());
    deps.get_mut("crosswatch-query")
        .expect("query is a member")
        .insert("opencv".into());
    assert_eq!(
        violations(&deps),
        [
            "crosswatch-ingest → crosswatch-eval is a forbidden edge",
            "crosswatch-query → opencv: query, fusion and the store never decode or draw video",
        ]
    );
}

/// `text` without comments, string and char literals (so that `crate::x` in a doc
/// comment or a message is no import).
fn code_only(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < b.len() {
        match b[i] {
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                i += 2;
                while i + 1 < b.len() && !(b[i] == b'*' && b[i + 1] == b'/') {
                    i += 1;
                }
                i += 2;
            }
            b'r' if b.get(i + 1) == Some(&b'#') || b.get(i + 1) == Some(&b'"') => {
                // A raw string r"…" or r#"…"# (or an identifier ending in r: copy it).
                let mut j = i + 1;
                while b.get(j) == Some(&b'#') {
                    j += 1;
                }
                if b.get(j) != Some(&b'"')
                    || (i > 0 && (b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_'))
                {
                    out.push('r');
                    i += 1;
                    continue;
                }
                let hashes = j - i - 1;
                i = j + 1;
                while i < b.len() {
                    if b[i] == b'"'
                        && b[i + 1..]
                            .iter()
                            .take(hashes)
                            .filter(|&&c| c == b'#')
                            .count()
                            == hashes
                    {
                        i += 1 + hashes;
                        break;
                    }
                    i += 1;
                }
                out.push_str("\"\"");
            }
            b'"' => {
                i += 1;
                while i < b.len() && b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("\"\"");
            }
            b'\'' if b.get(i + 2) == Some(&b'\'') || (b.get(i + 1) == Some(&b'\\')) => {
                // A char literal ('x' or '\n'); lifetimes ('a) stay.
                i += 1;
                while i < b.len() && b[i] != b'\'' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                i += 1;
                out.push_str("' '");
            }
            c => {
                out.push(c as char);
                i += 1;
            }
        }
    }
    out
}

/// The top-level modules of a crate's `src/` and the other top-level modules each
/// refers to by `crate::name` (the codebase's way to import across modules; `super::`
/// stays inside a module: its tests, its own submodules).
fn module_graph(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let mut uses: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut stack = vec![src.to_owned()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("a source folder") {
            let path = entry.expect("an entry").path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            if path.extension().is_none_or(|e| e != "rs") {
                continue;
            }
            let rel = path.strip_prefix(src).expect("under src");
            let mut parts: Vec<String> = rel
                .iter()
                .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_owned())
                .collect();
            if parts == ["lib"] || parts == ["main"] {
                continue;
            }
            let top = parts.remove(0);
            let text = code_only(&std::fs::read_to_string(&path).expect("a source file"));
            let refs = uses.entry(top.clone()).or_default();
            {
                let prefix = "crate::";
                for (at, _) in text.match_indices(prefix) {
                    let before = text[..at].chars().next_back();
                    if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                        continue;
                    }
                    let name: String = text[at + prefix.len()..]
                        .chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect();
                    refs.insert(name);
                }
                // `use crate::{a, b::c}`
                for (at, _) in text.match_indices(&format!("{prefix}{{")) {
                    let inner: String = text[at + prefix.len() + 1..]
                        .chars()
                        .take_while(|&c| c != '}')
                        .collect();
                    for item in inner.split(',') {
                        let name: String = item
                            .trim()
                            .chars()
                            .take_while(|c| c.is_alphanumeric() || *c == '_')
                            .collect();
                        refs.insert(name);
                    }
                }
            }
        }
    }
    let modules: BTreeSet<String> = uses.keys().cloned().collect();
    uses.iter()
        .map(|(m, refs)| {
            let refs = refs
                .iter()
                .filter(|r| modules.contains(*r) && *r != m)
                .cloned()
                .collect();
            (m.clone(), refs)
        })
        .collect()
}

/// The strongly connected components of more than one module (import circles).
fn circles(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    // Two modules are in one circle when each reaches the other.
    let reach = |from: &str| {
        let mut seen = BTreeSet::new();
        let mut todo = vec![from.to_owned()];
        while let Some(m) = todo.pop() {
            for n in graph.get(&m).into_iter().flatten() {
                if seen.insert(n.clone()) {
                    todo.push(n.clone());
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<&String, BTreeSet<String>> =
        graph.keys().map(|m| (m, reach(m))).collect();
    let mut done = BTreeSet::new();
    let mut out = Vec::new();
    for m in graph.keys() {
        if done.contains(m) || !reaches[m].contains(m) {
            continue;
        }
        let circle: Vec<String> = graph
            .keys()
            .filter(|n| reaches[m].contains(*n) && reaches[*n].contains(m))
            .cloned()
            .collect();
        done.extend(circle.iter().cloned());
        out.push(circle);
    }
    out
}

/// The `src/` folder of every workspace member.
fn member_sources(metadata: &serde_json::Value) -> Vec<(String, PathBuf)> {
    metadata["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            let manifest = PathBuf::from(p["manifest_path"].as_str().expect("a manifest"));
            (
                p["name"].as_str().expect("a name").to_owned(),
                manifest.parent().expect("a folder").join("src"),
            )
        })
        .collect()
}

#[test]
fn no_crate_has_a_module_import_circle() {
    let mut found = Vec::new();
    let members = member_sources(&metadata());
    assert!(members.len() >= ALLOWED.len());
    for (name, src) in members {
        for circle in circles(&module_graph(&src)) {
            found.push(format!("{name}: {}", circle.join(" ↔ ")));
        }
    }
    assert!(
        found.is_empty(),
        "module import circles:\n{}",
        found.join("\n")
    );
}

#[test]
fn the_circle_check_sees_imports_and_ignores_comments_and_strings() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path();
    std::fs::create_dir_all(src.join("c")).unwrap();
    for (file, text) in [
        ("lib.rs", "mod a; mod b; mod c; mod d;"),
        ("a.rs", "use crate::{b::X, d};\n"),
        (
            "b.rs",
            "// crate::d is only mentioned\nfn f() { g(\"crate::d\"); crate::c::h(); }",
        ),
        ("c/mod.rs", "mod inner;"),
        ("c/inner.rs", "use crate::a;\nmod t { use super::*; }"),
        ("d.rs", "/// [`crate::a`]\nfn z() {}"),
    ] {
        std::fs::write(src.join(file), text).unwrap();
    }
    let graph = module_graph(src);
    assert_eq!(graph["a"], BTreeSet::from(["b".into(), "d".into()]));
    assert_eq!(graph["b"], BTreeSet::from(["c".into()]));
    assert_eq!(graph["c"], BTreeSet::from(["a".into()]));
    assert!(graph["d"].is_empty());
    assert_eq!(circles(&graph), [vec!["a", "b", "c"]]);
}
