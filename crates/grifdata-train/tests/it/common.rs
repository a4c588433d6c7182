//! The small dataset the trainer tests share.

use std::path::Path;

use grifdata_format::splits::write_splits;
use grifdata_format::{
    CameraSpec, DatasetConfig, DatasetWriter, EncodedImage, EpisodeData, EpisodeMeta,
    EpisodeRecord, ExistingOutput, ImageCodec, Manifest, SourceFormat, SourceKind, SourceRange,
    SourceRecord,
};
use grifdata_split::{HoldoutBy, HoldoutSize, SplitOptions, split};

/// The colours and their names.
pub const COLORS: [(&str, [u8; 3]); 8] = [
    ("red", [230, 30, 30]),
    ("green", [30, 200, 40]),
    ("blue", [30, 40, 230]),
    ("yellow", [230, 220, 30]),
    ("purple", [150, 40, 200]),
    ("orange", [250, 140, 20]),
    ("white", [245, 245, 245]),
    ("black", [10, 10, 10]),
];

/// 240 episodes of 3 frames at 16x16: grey, then a block in one of 8 colours; "paint the block
/// {colour}", 3 scenes; 40 held out, budget 160. Actions are zero.
pub fn colour_dataset(root: &Path) {
    colour_dataset_with(root, 160, |_| [0.0; 7]);
}

/// [`colour_dataset`] with budget `budget` and every frame's action `action(colour)`.
pub fn colour_dataset_with(root: &Path, budget: u64, action: impl Fn(usize) -> [f32; 7]) {
    let camera = CameraSpec {
        name: "cam0".into(),
        width_px: 16,
        height_px: 16,
    };
    let mut w = DatasetWriter::create(
        root,
        DatasetConfig::new(5, vec![camera]),
        ExistingOutput::Refuse,
    )
    .unwrap();
    let hash = grifdata_format::content_hash(b"colours");
    let source = w
        .add_source(&SourceRecord {
            path: "colours".into(),
            content_hash: hash.clone(),
            size_bytes: 0,
            format: SourceFormat::Generated,
            order: None,
        })
        .unwrap();
    for e in 0..240u64 {
        let (name, rgb) = COLORS[(e % 8) as usize];
        let frame = |f: u64| {
            let mut px = vec![128u8; 16 * 16 * 3];
            if f > 0 {
                for y in 4..12 {
                    for x in 4..12 {
                        let at = (y * 16 + x) * 3;
                        px[at..at + 3].copy_from_slice(&rgb);
                    }
                }
            }
            EncodedImage::encode_rgb(&px, 16, 16, ImageCodec::Png).unwrap()
        };
        w.write_episode(&EpisodeData {
            meta: EpisodeMeta {
                episode_id: EpisodeRecord::derive_id(
                    &hash,
                    &SourceRange::Folder {
                        path: format!("ep{e}"),
                    },
                ),
                source,
                range: SourceRange::Folder {
                    path: format!("ep{e}"),
                },
                source_kind: SourceKind::Synthetic,
                scene_id: Some(format!("scene_{}", e % 3)),
                instruction: Some(format!("paint the block {name}")),
                instruction_variants: Vec::new(),
            },
            states: vec![0.0; 7 * 3],
            actions: (0..3).flat_map(|_| action((e % 8) as usize)).collect(),
            images: vec![(0..3).map(frame).collect()],
        })
        .unwrap();
    }
    w.finish().unwrap();
    let manifest = Manifest::read(root).unwrap().unwrap();
    let table = split(
        &manifest,
        &SplitOptions {
            holdout: HoldoutSize::Count(40),
            budgets: Some(vec![budget]),
            seed: 0,
            by: HoldoutBy::Episode,
        },
    )
    .unwrap()
    .0;
    write_splits(root, &table).unwrap();
}
