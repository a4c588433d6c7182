//! Integration tests of `grifdata-train`, one binary (a module per area).
#![allow(clippy::unwrap_used, reason = "tests fail loudly on unexpected errors")]

mod clip;
mod common;
mod gradients;
mod policy;
mod pretrain;
mod run;
