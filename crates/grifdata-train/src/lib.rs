//! `grifdata train` and `grifdata eval`: GRIF's contrastive task alignment on CPU.
//!
//! The model (grif-small, [`model`]) is written out layer by layer with explicit backward
//! passes ([`nn`]) around a packed SIMD matrix product ([`gemm`]): convolutions are im2col +
//! GEMM per sample, parallel over the batch; the transformer's linears are row-parallel
//! GEMMs. ARCHITECTURE.md records why (off-the-shelf Rust frameworks measured 3-14x slower
//! than PyTorch on this CPU) and what it costs.

pub mod gemm;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
pub mod step;
pub mod checkpoint;
pub mod data;
pub mod error;
pub mod eval;
pub mod run;
pub mod tokenize;

pub use error::{Result, TrainError};
pub use run::{Metrics, TaskInput, TrainOptions, TrainProgress, evaluate_run, train};
