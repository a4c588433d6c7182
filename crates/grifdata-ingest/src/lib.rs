//! Source readers and the ingest pipeline of `grifdata ingest`: ROS 2 MCAP logs ([`mcap_source`],
//! with [`cdr`] decoding) and BridgeData raw folders ([`bridge`], with the safe numpy-aware
//! [`pickle`] reader), aligned to the control rate ([`align`]) by a [`recipe`], decoded and
//! resized on a thread pool ([`frame`]) and streamed into a dataset in a deterministic order
//! ([`run`]).
//!
//! ```no_run
//! let bytes = std::fs::read("traj0/obs_dict.pkl").unwrap();
//! let value = grifdata_ingest::pickle::load(&bytes).unwrap();
//! let state = value.get("full_state").and_then(|v| v.as_array()).unwrap();
//! assert_eq!(state.shape.len(), 2);
//! ```

mod align;
mod bridge;
pub mod cdr;
mod error;
pub mod frame;
pub mod jpeg;
pub mod mcap_source;
pub mod pickle;
pub mod recipe;
pub mod rosbag2;
pub mod run;

pub use error::{IngestError, Problem};
pub use frame::{Fit, ImageOptions};
pub use grifdata_format::Silent;
pub use recipe::Recipe;
pub use run::{Events, IngestOptions, IngestReport, ingest};
