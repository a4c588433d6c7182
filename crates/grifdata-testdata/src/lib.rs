//! The test files that grifdata's tests read, kept in this crate's `data/` folder, and the
//! one way to find them. Every test in the workspace reaches a fixture through [`path`], so
//! the files can move without touching a test.
//!
//! `data/` holds real-client files: ROS 2 MCAP logs from the official Python writer, numpy
//! pickles in BridgeData's raw layout, deliberately broken files, upstream sample bags (with
//! their licence notes in `data/third_party/LICENSES.md`) and a dataset written by lerobot.
//! `data/README.md` lists each file and what a correct ingest makes of it; `data/gen/`
//! holds the generators that remake them byte for byte.
//!
//! ```
//! let log = grifdata_testdata::path("mcap/teleop_compressed.mcap");
//! assert!(log.is_file());
//! ```

use std::path::PathBuf;

/// The folder that holds every fixture.
#[must_use]
pub fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/data"))
}

/// A fixture by its path relative to [`root`] (`mcap/teleop_compressed.mcap`,
/// `bridge_raw`, `expected.json`).
///
/// # Panics
/// When the file does not exist: a test that names a missing fixture is wrong, and says which.
#[must_use]
pub fn path(relative: &str) -> PathBuf {
    let path = root().join(relative);
    assert!(
        path.exists(),
        "test fixture {} does not exist (fixtures live in crates/grifdata-testdata/data; see its README.md)",
        path.display()
    );
    path
}
