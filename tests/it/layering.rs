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
    ("grifdata-sweep", 5),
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
