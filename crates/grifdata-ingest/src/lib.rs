//! Source readers for `grifdata ingest`. So far: [`cdr`], ROS 2 CDR decoding of the message
//! types ingest maps, and [`pickle`], a reader for the Python pickles
//! of BridgeData raw trajectories that rebuilds numpy arrays and refuses every other global,
//! so that a pickle can never run code.
//!
//! ```no_run
//! let bytes = std::fs::read("traj0/obs_dict.pkl").unwrap();
//! let value = grifdata_ingest::pickle::load(&bytes).unwrap();
//! let state = value.get("full_state").and_then(|v| v.as_array()).unwrap();
//! assert_eq!(state.shape.len(), 2);
//! ```

pub mod cdr;
pub mod pickle;
