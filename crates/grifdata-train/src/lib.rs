//! `grifdata train` and `grifdata eval`: GRIF's contrastive task alignment on CPU.
//!
//! The model (grif-small, [`model`]) is written out layer by layer with explicit backward
//! passes ([`nn`]) around a packed SIMD matrix product ([`gemm`]): convolutions are im2col +
//! GEMM over groups of samples, parallel over fixed chunks of the batch; the transformer's
//! linears are row-parallel GEMMs. ARCHITECTURE.md records why (off-the-shelf Rust frameworks measured 3-14x slower
//! than PyTorch on this CPU) and what it costs.

pub mod bc;
mod checkpoint;
mod clip;
mod config;
mod conv_tower;
mod data;
pub mod ema;
mod error;
pub mod eval;
mod gemm;
pub mod heldout;
pub mod loss;
pub mod model;
pub mod nn;
pub mod optim;
mod params;
pub mod policy;
pub mod pretrain;
pub mod run;
mod run_dir;
mod stack;
pub mod step;
pub mod target;
mod text;
pub mod tokenize;
mod vit;

pub use error::{Result, TrainError};

pub use pretrain::{PretrainMetrics, PretrainOptions, pretrain};
pub use run::{Metrics, TaskInput, TrainOptions, evaluate_run, train};
