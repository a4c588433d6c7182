//! `schemas/` holds JSON Schemas generated from the Rust types; this test fails when they
//! drift. Regenerate with `GRIFDATA_UPDATE_SCHEMAS=1 cargo test --test it schemas_drift`.

#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

use crate::support;

use std::path::Path;

fn check(file: &str, schema: &schemars::Schema) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("schemas")
        .join(file);
    let generated = format!("{}\n", serde_json::to_string_pretty(schema).unwrap());
    if std::env::var_os("GRIFDATA_UPDATE_SCHEMAS").is_some() {
        std::fs::write(&path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "schemas/{file} differs from the Rust types; run GRIFDATA_UPDATE_SCHEMAS=1 cargo test --test it schemas_drift and commit the result"
    );
}

#[test]
fn info_schema_matches_the_types() {
    check(
        "info.schema.json",
        &schemars::schema_for!(grifdata_format::Info),
    );
}

#[test]
fn manifest_schema_matches_the_types() {
    check(
        "manifest.schema.json",
        &schemars::schema_for!(grifdata_format::Manifest),
    );
}

fn assert_conforms(schema_file: &str, instance: &serde_json::Value) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("schemas")
        .join(schema_file);
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let validator = jsonschema::validator_for(&schema).unwrap();
    let errors: Vec<String> = validator
        .iter_errors(instance)
        .map(|e| e.to_string())
        .collect();
    assert!(errors.is_empty(), "{schema_file}: {errors:?}");
}

#[test]
fn real_files_conform_to_the_committed_schemas() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = dir.path().join("ds");
    support::write_sample_dataset(&dataset, 3, 4);
    let read = |path: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    };
    assert_conforms("info.schema.json", &read(&dataset.join("meta/info.json")));
    assert_conforms(
        "manifest.schema.json",
        &read(&dataset.join("meta/grif/manifest.json")),
    );
    let reference = grifdata_testdata::path("lerobot_v30_reference/meta/info.json");
    assert_conforms("info.schema.json", &read(&reference));
    // The check can fail: a manifest with a bad source kind is rejected.
    let mut broken = read(&dataset.join("meta/grif/manifest.json"));
    broken["episodes"][0]["source_kind"] = serde_json::json!("telepathy");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("schemas/manifest.schema.json");
    let schema: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert!(
        !jsonschema::validator_for(&schema)
            .unwrap()
            .is_valid(&broken)
    );
}
