//! The held-out evaluation both trainers use: the held-out set of the dataset's split
//! ([`heldout_set`], [`HeldOut`]: the frames retrieval needs, or every frame, which the
//! policy's action error reads), a retrieval run's validation set built the same way from
//! its own pairs ([`validation_set`]), and the retrieval scores of the aligned towers on
//! either ([`evaluate`]: `grifdata train`, `grifdata eval`). The policy's action error on the
//! held-out episodes is the policy trainer's (`bc::heldout`).

use std::collections::HashMap;
use std::path::Path;

use grifdata_format::Manifest;
use grifdata_format::rng::Rng;
use grifdata_format::splits::read_splits;
use grifdata_plan::Plan;

use crate::config::TaskInput;
use crate::data::{Augment, FrameCache, write_image_input};
use crate::error::{Result, TrainError};
use crate::eval::{Retrieval, retrieval};
use crate::loss::normalize_rows;
use crate::model::Model;
use crate::tokenize::{TextTokenizer, trim_tokens};

/// The held-out evaluation set: one (first frame, final frame, instruction) per episode.
#[derive(Debug, Clone, Default)]
pub struct HeldOut {
    /// (episode row, final frame index).
    pub episodes: Vec<(u64, u32)>,
    /// Instruction per episode.
    pub instructions: Vec<String>,
    /// Scene per episode.
    pub scenes: Vec<String>,
}

impl HeldOut {
    /// The (episode row, frame) keys retrieval needs: first and final frames.
    pub fn frames(&self) -> impl Iterator<Item = (u64, u32)> + '_ {
        self.episodes
            .iter()
            .flat_map(|(e, last)| [(*e, 0), (*e, *last)])
    }

    /// The (episode row, frame) keys of every frame of the episodes, which the policy's
    /// action error reads.
    pub fn every_frame(&self) -> impl Iterator<Item = (u64, u32)> + '_ {
        self.episodes
            .iter()
            .flat_map(|&(e, last)| (0..=last).map(move |f| (e, f)))
    }
}

/// Reads the held-out set of the dataset's split.
pub fn heldout_set(root: &Path) -> Result<HeldOut> {
    let manifest = Manifest::read(root)?
        .ok_or_else(|| TrainError::Data(format!("{} has no grifdata manifest", root.display())))?;
    let split = read_splits(root)?.ok_or_else(|| {
        TrainError::Data(format!(
            "{} has no split; run `grifdata split` first",
            root.display()
        ))
    })?;
    let mut h = HeldOut::default();
    for row in split.rows.iter().filter(|r| r.heldout) {
        let e = manifest
            .episodes
            .get(row.episode_index as usize)
            .filter(|e| e.provenance.episode_id == row.episode_id)
            .ok_or_else(|| {
                TrainError::Data(
                    "the split does not match the dataset (it changed since); split it again"
                        .into(),
                )
            })?;
        let Some(instruction) = &e.provenance.instruction else {
            continue;
        };
        if e.length < 2 {
            continue;
        }
        h.episodes.push((e.episode_index, (e.length - 1) as u32));
        h.instructions.push(instruction.clone());
        h.scenes
            .push(e.provenance.scene_id.clone().unwrap_or_default());
    }
    if h.episodes.len() < 2 {
        return Err(TrainError::Data(format!(
            "the held-out set has {} usable episodes; retrieval needs at least 2: split again holding out more",
            h.episodes.len()
        )));
    }
    Ok(h)
}

/// The validation set of a run: a seeded `share` of the episodes its training pairs come
/// from (at least 2 when there are 4 or more), one (first frame, final frame,
/// instruction) per episode, as the held-out set is built. The pairs of these episodes are
/// not trained on.
pub fn validation_set(
    manifest: &Manifest,
    plan: &Plan,
    tasks: &[String],
    share: f64,
    seed: u64,
) -> Result<HeldOut> {
    let mut h = HeldOut::default();
    if share <= 0.0 {
        return Ok(h);
    }
    let mut task_of: std::collections::BTreeMap<u64, u64> = std::collections::BTreeMap::new();
    for p in &plan.pairs {
        task_of.entry(p.episode_index).or_insert(p.task_index);
    }
    let mut episodes: Vec<u64> = task_of.keys().copied().collect();
    if episodes.len() < 4 {
        return Ok(h);
    }
    #[allow(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss,
        reason = "a share of an episode count"
    )]
    let take = ((episodes.len() as f64 * share.min(0.5)).round() as usize).max(2);
    Rng::new(seed, 0x5641_4C49_4441_5445).shuffle(&mut episodes);
    episodes.truncate(take);
    episodes.sort_unstable();
    for e in episodes {
        let Some(record) = manifest.episodes.get(e as usize).filter(|r| r.length >= 2) else {
            continue;
        };
        h.episodes.push((e, (record.length - 1) as u32));
        h.instructions.push(tasks[task_of[&e] as usize].clone());
        h.scenes
            .push(record.provenance.scene_id.clone().unwrap_or_default());
    }
    Ok(h)
}

/// Embeds the held-out set and scores retrieval in batches of 256 and 64.
pub fn evaluate(
    model: &Model,
    tokenizer: &TextTokenizer,
    frames: &FrameCache,
    heldout: &HeldOut,
    input: TaskInput,
) -> Result<(Retrieval, Retrieval)> {
    let c = &model.config;
    let per = c.in_channels * c.image_size * c.image_size;
    let n = heldout.episodes.len();
    let mut image = Vec::with_capacity(n * c.embed);
    let mut text = Vec::with_capacity(n * c.embed);
    for chunk in (0..n).collect::<Vec<_>>().chunks(256) {
        let mut images = vec![0.0; chunk.len() * per];
        let mut tokens = Vec::new();
        let mut lens = Vec::new();
        for (k, &i) in chunk.iter().enumerate() {
            let (e, last) = heldout.episodes[i];
            write_image_input(
                frames,
                e,
                0,
                last,
                input,
                c,
                &Augment::NONE,
                &mut images[k * per..(k + 1) * per],
            )?;
            let (ids, len) = tokenizer.encode(&heldout.instructions[i])?;
            tokens.extend(ids);
            lens.push(len);
        }
        trim_tokens(&mut tokens, &lens, c.max_len);
        image.extend(model.image_forward(&images, chunk.len(), false).0);
        text.extend(
            model
                .text_forward_keep(&tokens, &lens, chunk.len(), false)
                .0,
        );
    }
    normalize_rows(&mut image, c.embed);
    normalize_rows(&mut text, c.embed);
    let mut ids: HashMap<&str, u32> = HashMap::new();
    let classes: Vec<u32> = heldout
        .instructions
        .iter()
        .map(|s| {
            let next = ids.len() as u32;
            *ids.entry(s.as_str()).or_insert(next)
        })
        .collect();
    Ok((
        retrieval(&text, &image, c.embed, &classes, &heldout.scenes, 256),
        retrieval(&text, &image, c.embed, &classes, &heldout.scenes, 64),
    ))
}
