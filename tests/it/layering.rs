//! The layering rule of ARCHITECTURE.md, enforced: crates depend only on lower layers, and the
//! format crate at the bottom pulls in no HTTP client, ML framework, renderer or source reader.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use serde_json::Value;

/// Layer of every workspace crate; a crate may depend only on crates of a lower layer.
/// Keep in sync with the crate table of ARCHITECTURE.md.
const LAYERS: &[(&str, u32)] = &[
    ("grifdata-testdata", 0),
    ("grifdata-format", 0),
    ("grifdata-sim", 1),
    ("grifdata-augment", 2),
    ("grifdata-ingest", 2),
    ("grifdata-split", 2),
    ("grifdata-plan", 3),
    ("grifdata-train", 4),
    ("grifdata-rollout", 5),
    ("grifdata-sweep", 6),
    ("grifdata", 100),
];

/// The fixture crate: a dev-dependency only, never shipped in a build.
const TEST_ONLY: &str = "grifdata-testdata";

/// Crates the format layer must never reach, even transitively.
const FORBIDDEN_IN_FORMAT: &[&str] = &[
    "reqwest",
    "hyper",
    "tokio",
    "candle-core",
    "burn",
    "tch",
    "tokenizers",
    "plotters",
    "mcap",
];

fn metadata() -> Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let output = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--locked"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).unwrap()
}

/// package id -> (name, normal dependency ids).
fn graph(meta: &Value) -> BTreeMap<String, (String, Vec<String>)> {
    let names: BTreeMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    meta["resolve"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|node| {
            let id = node["id"].as_str().unwrap().to_owned();
            let deps = node["deps"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|d| {
                    d["dep_kinds"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|k| k["kind"].is_null())
                })
                .map(|d| d["pkg"].as_str().unwrap().to_owned())
                .collect();
            (id.clone(), (names[id.as_str()].to_owned(), deps))
        })
        .collect()
}

#[test]
fn workspace_crates_depend_only_downward() {
    let meta = metadata();
    let graph = graph(&meta);
    let layers: BTreeMap<&str, u32> = LAYERS.iter().copied().collect();
    let members: BTreeSet<&str> = meta["workspace_members"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m.as_str().unwrap())
        .collect();
    for member in &members {
        let (name, deps) = &graph[*member];
        let Some(layer) = layers.get(name.as_str()) else {
            panic!("workspace crate {name} has no layer; add it to LAYERS and ARCHITECTURE.md");
        };
        for dep in deps {
            let dep_name = &graph[dep].0;
            assert!(
                dep_name != TEST_ONLY,
                "{name} depends on {TEST_ONLY} outside [dev-dependencies]: the fixtures are for tests only"
            );
            if let Some(dep_layer) = layers.get(dep_name.as_str()) {
                assert!(
                    dep_layer < layer,
                    "{name} (layer {layer}) depends on {dep_name} (layer {dep_layer}): only lower layers are allowed"
                );
            }
        }
    }
}

#[test]
fn the_format_crate_stays_at_the_bottom() {
    let graph = graph(&metadata());
    let root = graph
        .iter()
        .find(|(_, (name, _))| name == "grifdata-format")
        .map(|(id, _)| id.clone())
        .unwrap();
    let mut seen = BTreeSet::new();
    let mut stack = vec![root];
    while let Some(id) = stack.pop() {
        for dep in &graph[&id].1 {
            if seen.insert(dep.clone()) {
                stack.push(dep.clone());
            }
        }
    }
    let reached: BTreeSet<&str> = seen.iter().map(|id| graph[id].0.as_str()).collect();
    for forbidden in FORBIDDEN_IN_FORMAT {
        assert!(
            !reached.contains(forbidden),
            "grifdata-format reaches {forbidden}"
        );
    }
    let internal: Vec<&&str> = reached
        .iter()
        .filter(|n| n.starts_with("grifdata"))
        .collect();
    assert!(
        internal.is_empty(),
        "grifdata-format depends on {internal:?}"
    );
    // The walk itself works: the crate does reach its real dependencies.
    assert!(
        reached.contains("parquet") && reached.contains("serde"),
        "{reached:?}"
    );
}

/// Module cycles known today, each with the issue that removes it. A new cycle fails the
/// test below; one that disappears must be taken off this list.
const KNOWN_MODULE_CYCLES: &[(&str, &[&str])] = &[];

/// The modules of one level of a crate: `src/x.rs` and `src/x/` are module `x`. For each,
/// the sibling modules its files name (`crate::y` at the top level; `super::y` or
/// `crate::parent::y` one level down).
fn module_graph(dir: &std::path::Path, parent: Option<&str>) -> BTreeMap<String, BTreeSet<String>> {
    fn files(path: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        if path.is_dir() {
            for entry in std::fs::read_dir(path).unwrap() {
                files(&entry.unwrap().path(), out);
            }
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path.to_path_buf());
        }
    }
    let mut modules: BTreeMap<String, Vec<std::path::PathBuf>> = BTreeMap::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        if ["lib", "main", "mod"].contains(&name.as_str()) {
            continue;
        }
        if path.is_dir() || path.extension().is_some_and(|e| e == "rs") {
            files(&path, modules.entry(name).or_default());
        }
    }
    let names: BTreeSet<String> = modules.keys().cloned().collect();
    let prefixes: Vec<String> = match parent {
        None => vec!["crate::".into()],
        Some(p) => vec!["super::".into(), format!("crate::{p}::")],
    };
    modules
        .iter()
        .map(|(module, paths)| {
            let mut uses = BTreeSet::new();
            for path in paths {
                let text = std::fs::read_to_string(path).unwrap();
                // Strip comments so that doc links and prose do not count.
                let code: String = text
                    .lines()
                    .map(|l| l.split("//").next().unwrap_or(""))
                    .collect::<Vec<_>>()
                    .join("\n");
                // A nested file's `super::` is its own module, not a sibling.
                let nested = path.parent() != Some(dir);
                for prefix in &prefixes {
                    if nested && prefix == "super::" {
                        continue;
                    }
                    for (at, _) in code.match_indices(prefix.as_str()) {
                        let rest = &code[at + prefix.len()..];
                        let targets: Vec<String> = if let Some(group) = rest.strip_prefix('{') {
                            let end = group.find('}').unwrap_or(group.len());
                            group[..end]
                                .split(',')
                                .map(|t| t.trim().split("::").next().unwrap_or("").to_owned())
                                .collect()
                        } else {
                            vec![
                                rest.split(|c: char| !(c.is_alphanumeric() || c == '_'))
                                    .next()
                                    .unwrap_or("")
                                    .to_owned(),
                            ]
                        };
                        for target in targets {
                            if names.contains(&target) && &target != module {
                                uses.insert(target);
                            }
                        }
                    }
                }
            }
            (module.clone(), uses)
        })
        .collect()
}

/// The modules on a cycle of `graph`, each cycle as its sorted member list.
fn cycles(graph: &BTreeMap<String, BTreeSet<String>>) -> BTreeSet<Vec<String>> {
    let reaches = |from: &str, to: &str| -> bool {
        let mut stack = vec![from.to_owned()];
        let mut seen = BTreeSet::new();
        while let Some(m) = stack.pop() {
            for next in graph.get(&m).into_iter().flatten() {
                if next == to {
                    return true;
                }
                if seen.insert(next.clone()) {
                    stack.push(next.clone());
                }
            }
        }
        false
    };
    let mut out = BTreeSet::new();
    for a in graph.keys() {
        if !reaches(a, a) {
            continue;
        }
        let mut members: Vec<String> = graph
            .keys()
            .filter(|b| *b == a || (reaches(a, b) && reaches(b, a)))
            .cloned()
            .collect();
        members.sort();
        out.insert(members);
    }
    out
}

#[test]
fn no_module_imports_a_module_that_imports_it() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut crates = vec![("grifdata".to_owned(), root.join("src"))];
    for entry in std::fs::read_dir(root.join("crates")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        crates.push((name, path.join("src")));
    }
    let mut found = Vec::new();
    for (name, src) in &crates {
        let mut levels = vec![(src.clone(), None)];
        for entry in std::fs::read_dir(src).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                let module = path.file_name().unwrap().to_string_lossy().into_owned();
                levels.push((path, Some(module)));
            }
        }
        for (dir, parent) in levels {
            for cycle in cycles(&module_graph(&dir, parent.as_deref())) {
                let members: Vec<String> = cycle
                    .iter()
                    .map(|m| match &parent {
                        Some(p) => format!("{p}::{m}"),
                        None => m.clone(),
                    })
                    .collect();
                found.push((name.clone(), members));
            }
        }
    }
    let known: Vec<(String, Vec<String>)> = KNOWN_MODULE_CYCLES
        .iter()
        .map(|(c, ms)| {
            (
                (*c).to_owned(),
                ms.iter().map(|m| (*m).to_owned()).collect(),
            )
        })
        .collect();
    let new: Vec<_> = found.iter().filter(|f| !known.contains(f)).collect();
    assert!(
        new.is_empty(),
        "modules that import each other (break the cycle: move the shared types down into a module both use): {new:?}"
    );
    let gone: Vec<_> = known.iter().filter(|k| !found.contains(k)).collect();
    assert!(
        gone.is_empty(),
        "these cycles are gone; take them off KNOWN_MODULE_CYCLES: {gone:?}"
    );
}

#[test]
fn the_cycle_check_finds_a_cycle() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.rs"), "use crate::b::Thing;\n").unwrap();
    std::fs::write(dir.path().join("b.rs"), "use crate::{a, c};\n").unwrap();
    std::fs::write(dir.path().join("c.rs"), "// crate::a in a comment\n").unwrap();
    let graph = module_graph(dir.path(), None);
    let found = cycles(&graph);
    assert_eq!(
        found.into_iter().collect::<Vec<_>>(),
        [vec!["a".to_owned(), "b".to_owned()]]
    );
}
