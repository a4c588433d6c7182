//! How well the text tower tells the trained tasks apart ([`TaskSeparation`]): the cosine
//! between f(l) of every two different instructions the run was labeled with. A text
//! tower trained by behaviour cloning alone keeps only what the policy already uses; on
//! the blocks suite it kept the direction and dropped the object (two objects' instructions
//! agreed to a cosine of 0.996-1.000, `bench/results/2026-12-25-policy-text-collapse.md`),
//! so the policy could not have told which object was meant whatever it saw.

use serde::{Deserialize, Serialize};

use super::model::PolicyModel;
use crate::error::Result;

/// Cosines at or above this count as two tasks the policy is told alike.
pub const ALIKE: f64 = 0.99;

/// f(l) of the run's instructions against each other.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSeparation {
    /// Distinct instructions compared.
    pub instructions: usize,
    /// Mean cosine over every pair of different instructions.
    pub mean_cosine: f64,
    /// Pairs at or above [`ALIKE`].
    pub alike_pairs: usize,
    /// Every pair.
    pub pairs: usize,
    /// The closest pair and its cosine.
    pub closest: (String, String, f64),
}

impl TaskSeparation {
    /// Measures `model`'s text tower on `instructions` (duplicates are compared once);
    /// `None` with fewer than two distinct ones.
    pub fn measure(model: &PolicyModel, instructions: &[&str]) -> Result<Option<Self>> {
        let mut texts: Vec<&str> = instructions.to_vec();
        texts.sort_unstable();
        texts.dedup();
        if texts.len() < 2 {
            return Ok(None);
        }
        let e = model.instruction_embeddings(&texts)?;
        let d = e.len() / texts.len();
        let row = |i: usize| &e[i * d..(i + 1) * d];
        let (mut sum, mut alike, mut pairs) = (0.0, 0, 0);
        let mut closest = (0, 1, f64::NEG_INFINITY);
        for i in 0..texts.len() {
            for j in i + 1..texts.len() {
                let c: f64 = row(i)
                    .iter()
                    .zip(row(j))
                    .map(|(a, b)| f64::from(*a) * f64::from(*b))
                    .sum();
                sum += c;
                pairs += 1;
                alike += usize::from(c >= ALIKE);
                if c > closest.2 {
                    closest = (i, j, c);
                }
            }
        }
        Ok(Some(TaskSeparation {
            instructions: texts.len(),
            mean_cosine: sum / pairs as f64,
            alike_pairs: alike,
            pairs,
            closest: (
                texts[closest.0].to_owned(),
                texts[closest.1].to_owned(),
                closest.2,
            ),
        }))
    }
}
