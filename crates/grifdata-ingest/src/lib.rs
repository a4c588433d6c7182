//! Source readers and the ingest pipeline of `grifdata ingest`. Each source format implements
//! one interface ([`source::Format`]): ROS 2 MCAP logs ([`source::mcap`]) and rosbag2 `SQLite`
//! bags ([`source::rosbag2`]), decoded by [`cdr`], and BridgeData raw folders
//! ([`source::bridge`], with the safe numpy-aware [`pickle`] reader), and RLDS (TFDS
//! `TFRecord`) shards ([`source::rlds`]). The pipeline ([`run`])
//! scans every source, decides the dataset's cameras and widths once (`layout`), then reads
//! the episodes, aligned to the control rate (`align`) by a [`recipe`], decoded and resized on
//! a thread pool ([`frame`]), into a dataset in a deterministic order. A skipped record
//! carries a typed reason ([`Skip`]) with its fix.
//!
//! ```no_run
//! let bytes = std::fs::read("traj0/obs_dict.pkl").unwrap();
//! let value = grifdata_ingest::pickle::load(&bytes).unwrap();
//! let state = value.get("full_state").and_then(|v| v.as_array()).unwrap();
//! assert_eq!(state.shape.len(), 2);
//! ```

mod align;
pub mod cdr;
mod error;
pub mod frame;
pub mod jpeg;
mod layout;
pub mod log_error;
pub mod pickle;
pub mod recipe;
pub mod run;
pub mod shard;
mod skip;
pub mod source;

pub use error::{IngestError, Problem};
pub use frame::{Fit, ImageOptions, JpegPath};
pub use grifdata_format::Silent;
pub use recipe::Recipe;
pub use run::{Events, IngestOptions, IngestReport, ingest};
pub use skip::{Backwards, Hdf5Skip, Skip, Span};

/// `n` and a noun, plural unless `n` is 1 ("1 episode", "3 episodes").
#[must_use]
pub fn plural(n: u64, noun: &str) -> String {
    if n == 1 {
        format!("1 {noun}")
    } else {
        format!("{n} {noun}s")
    }
}
