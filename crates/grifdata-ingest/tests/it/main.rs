//! Integration tests of `grifdata-ingest`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod bad_inputs;
mod bridge_pickles;
mod corpus;
mod decoders;
mod discover;
mod hashes;
mod hdf5;
mod mcap_messages;
mod rlds;
mod rosbag1;
mod rosbag2;
