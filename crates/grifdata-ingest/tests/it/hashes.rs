//! Source identity: BLAKE3 for a new dataset, SHA-256 kept in one begun with it.

use grifdata_format::Manifest;
use grifdata_ingest::{Silent, ingest};

#[test]
fn new_datasets_hash_sources_with_blake3_and_older_ones_keep_sha256() {
    let corpus = grifdata_testdata::path("corpus");
    let first = corpus.join("w1_raw_rgb8_zstd_chunked.mcap");
    let second = corpus.join("w1_png_lz4_chunked.mcap");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ds");

    let report = ingest(
        &crate::bad_inputs::options(vec![first.clone()], &out),
        &Silent,
    )
    .unwrap();
    assert_eq!(report.new_episodes, 1, "{:?}", report.problems);
    let bytes = std::fs::read(&first).unwrap();
    let manifest = Manifest::read(&out).unwrap().unwrap();
    assert_eq!(
        manifest.sources[0].content_hash,
        format!("blake3:{}", blake3::hash(&bytes).to_hex())
    );

    // The same dataset as a version before BLAKE3 wrote it: its source named by SHA-256.
    let path = out.join("meta/grif/manifest.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let old = grifdata_format::content_hash(&bytes);
    std::fs::write(&path, text.replace(&manifest.sources[0].content_hash, &old)).unwrap();

    // Given again with a new source: the old one is recognised, the new one is named by
    // the dataset's algorithm.
    let again = ingest(
        &crate::bad_inputs::options(vec![first, second.clone()], &out),
        &Silent,
    )
    .unwrap();
    assert_eq!(
        (again.sources_already_ingested, again.new_episodes),
        (1, 1),
        "{:?}",
        again.problems
    );
    let manifest = Manifest::read(&out).unwrap().unwrap();
    let hashes: Vec<&str> = manifest
        .sources
        .iter()
        .map(|s| s.content_hash.as_str())
        .collect();
    let second_hash = grifdata_format::content_hash(&std::fs::read(&second).unwrap());
    assert_eq!(hashes, [old.as_str(), second_hash.as_str()]);
}
