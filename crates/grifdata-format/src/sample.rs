//! Deterministic sample episodes with real encoded images, for tests, benchmarks and examples.
//!
//! The pattern follows the lerobot reference dataset's generator: a colour gradient with a
//! white square that moves from frame to frame, and state `e + 0.1 f + 0.01 j`.

use std::path::Path;

use crate::error::Result;
use crate::image::{EncodedImage, ImageCodec};
use crate::manifest::{
    EpisodeRecord, SourceFormat, SourceKind, SourceRange, SourceRecord, content_hash,
};
use crate::writer::{
    CameraSpec, DatasetConfig, DatasetWriter, EpisodeData, EpisodeMeta, ExistingOutput,
    WriteSummary,
};

/// Writes a dataset at `path` with one `cam0` camera of `(width, height)` pixels at 5 fps and
/// one sample episode per `(frames, instruction)` entry.
pub fn write_dataset(
    path: &Path,
    (width_px, height_px): (u32, u32),
    episodes: &[(u64, Option<&str>)],
    codec: ImageCodec,
) -> Result<WriteSummary> {
    let camera = CameraSpec {
        name: "cam0".into(),
        width_px,
        height_px,
    };
    let mut writer = DatasetWriter::create(
        path,
        DatasetConfig::new(5, vec![camera]),
        ExistingOutput::Refuse,
    )?;
    let source = writer.add_source(&SourceRecord {
        path: "grifdata-format::sample".into(),
        content_hash: content_hash(b"grifdata sample"),
        size_bytes: 0,
        format: SourceFormat::Generated,
        order: None,
    })?;
    for (index, (frames, instruction)) in (0_u64..).zip(episodes) {
        writer.write_episode(&episode(
            index,
            *frames,
            &[(width_px, height_px)],
            codec,
            source,
            *instruction,
        )?)?;
    }
    writer.finish()
}

/// RGB8 pixels of frame `frame` of episode `episode`.
#[must_use]
pub fn frame_pixels(episode: u64, frame: u64, width_px: u32, height_px: u32) -> Vec<u8> {
    let (w, h) = (u64::from(width_px), u64::from(height_px));
    let side = (w.min(h) / 8).max(1);
    let row0 = (8 + frame * 10) % h.saturating_sub(side).max(1);
    let col0 = (8 + episode * 30) % w.saturating_sub(side).max(1);
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            if (row0..row0 + side).contains(&y) && (col0..col0 + side).contains(&x) {
                rgb.extend_from_slice(&[255, 255, 255]);
            } else {
                rgb.extend_from_slice(&[
                    ((x * 2) % 256) as u8,
                    ((y * 2) % 256) as u8,
                    ((episode * 60 + frame * 10) % 256) as u8,
                ]);
            }
        }
    }
    rgb
}

/// A sample episode: `frames` frames, one camera per entry of `cameras` (width, height).
pub fn episode(
    episode: u64,
    frames: u64,
    cameras: &[(u32, u32)],
    codec: ImageCodec,
    source: u64,
    instruction: Option<&str>,
) -> Result<EpisodeData> {
    let states: Vec<f32> = (0..frames)
        .flat_map(|f| (0..7).map(move |j| episode as f32 + 0.1 * f as f32 + 0.01 * j as f32))
        .collect();
    let actions = states.iter().map(|s| s + 0.5).collect();
    let images = cameras
        .iter()
        .map(|&(w, h)| {
            (0..frames)
                .map(|f| EncodedImage::encode_rgb(&frame_pixels(episode, f, w, h), w, h, codec))
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<Vec<_>>>()?;
    let range = SourceRange::Bytes {
        start: episode * 1000,
        end: episode * 1000 + 1000,
    };
    Ok(EpisodeData {
        meta: EpisodeMeta {
            episode_id: EpisodeRecord::derive_id(
                &crate::manifest::content_hash(b"grifdata sample"),
                &range,
            ),
            source,
            range,
            source_kind: if episode % 3 == 2 {
                SourceKind::Scripted
            } else {
                SourceKind::Teleop
            },
            scene_id: Some(format!("sample_scene_{:02}", episode % 4)),
            instruction: instruction.map(str::to_owned),
            instruction_variants: Vec::new(),
        },
        states,
        actions,
        images,
    })
}
