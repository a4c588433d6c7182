//! Training inputs: the frames a plan needs, decoded once on worker threads into an in-memory
//! cache, and batches assembled from it with augmentation on a prefetch thread, so the
//! optimizer never waits for JPEG decoding.

use std::collections::{HashMap, HashSet};

use arrow_array::cast::AsArray;
use arrow_array::types::Int64Type;
use arrow_array::{Array, RecordBatch};
use grifdata_format::Dataset;
use grifdata_format::rng::Rng;
use rayon::prelude::*;

use crate::config::TaskInput;
use crate::error::{Result, TrainError};
use crate::model::ModelConfig;

/// Decoded RGB frames keyed by (episode row, frame index).
#[derive(Debug, Default)]
pub struct FrameCache {
    /// Width of every frame.
    pub width: usize,
    /// Height of every frame.
    pub height: usize,
    index: HashMap<(u64, u32), usize>,
    pixels: Vec<u8>,
}

impl FrameCache {
    /// RGB8 pixels of a frame.
    #[must_use]
    pub fn get(&self, episode_index: u64, frame: u32) -> Option<&[u8]> {
        let n = self.width * self.height * 3;
        self.index
            .get(&(episode_index, frame))
            .map(|i| &self.pixels[i * n..(i + 1) * n])
    }

    /// Frames held.
    #[must_use]
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// No frames.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }
}

/// The first camera of the dataset (`observation.images.<name>`).
pub fn first_camera(dataset: &Dataset) -> Result<String> {
    dataset
        .info
        .features
        .keys()
        .find(|k| k.starts_with("observation.images."))
        .cloned()
        .ok_or_else(|| {
            TrainError::Data(format!(
                "{} has no camera feature (observation.images.*)",
                dataset.root.display()
            ))
        })
}

fn int_column<'a>(batch: &'a RecordBatch, name: &str) -> Option<&'a arrow_array::Int64Array> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_primitive_opt::<Int64Type>())
}

/// Calls `f` with every record batch of the dataset's data files, with the file and the
/// batch's episode and frame index columns.
fn each_batch(
    dataset: &Dataset,
    f: &mut dyn FnMut(
        &std::path::Path,
        &RecordBatch,
        &arrow_array::Int64Array,
        &arrow_array::Int64Array,
    ) -> Result<()>,
) -> Result<()> {
    for file in dataset.data_files()? {
        for batch in dataset.frames(&file, 4096)? {
            let batch = batch.map_err(|e| TrainError::Data(format!("{}: {e}", file.display())))?;
            let (Some(ep), Some(fr)) = (
                int_column(&batch, "episode_index"),
                int_column(&batch, "frame_index"),
            ) else {
                return Err(TrainError::Data(format!(
                    "{}: no episode_index / frame_index columns",
                    file.display()
                )));
            };
            f(&file, &batch, ep, fr)?;
        }
    }
    Ok(())
}

/// Reads and decodes the `wanted` frames of `camera`, in parallel.
pub fn load_frames(
    dataset: &Dataset,
    camera: &str,
    wanted: &HashSet<(u64, u32)>,
    progress: &(dyn Fn(u64, u64) + Sync),
) -> Result<FrameCache> {
    let mut encoded: Vec<((u64, u32), Vec<u8>)> = Vec::with_capacity(wanted.len());
    each_batch(dataset, &mut |file, batch, ep, fr| {
        let images = batch
            .column_by_name(camera)
            .and_then(|c| grifdata_format::schema::image_bytes(c.as_ref()))
            .ok_or_else(|| {
                TrainError::Data(format!(
                    "{}: column {camera} is not an image struct",
                    file.display()
                ))
            })?;
        for r in 0..batch.num_rows() {
            let key = (ep.value(r) as u64, fr.value(r) as u32);
            if wanted.contains(&key) && !images.is_null(r) {
                encoded.push((key, images.value(r).to_vec()));
            }
        }
        Ok(())
    })?;
    let missing = wanted.len() - encoded.len();
    if missing > 0 {
        return Err(TrainError::Data(format!(
            "{missing} of {} planned frames are not in {}; the plan is stale, rerun `grifdata plan`",
            wanted.len(),
            dataset.root.display()
        )));
    }
    encoded.sort_by_key(|(k, _)| *k);
    let total = encoded.len() as u64;
    let done = std::sync::atomic::AtomicU64::new(0);
    let decoded: Vec<Result<(u32, u32, Vec<u8>)>> = encoded
        .par_iter()
        .map(|((e, f), bytes)| {
            let img = grifdata_format::decode_rgb(bytes)
                .map_err(|err| TrainError::Data(format!("episode {e} frame {f}: {err}")))?;
            let n = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            if n.is_multiple_of(256) || n == total {
                progress(n, total);
            }
            Ok((img.width(), img.height(), img.into_raw()))
        })
        .collect();
    let mut cache = FrameCache::default();
    for (i, (((key, _), d), _)) in encoded.iter().zip(decoded).zip(0..).enumerate() {
        let (w, h, px) = d?;
        if i == 0 {
            cache.width = w as usize;
            cache.height = h as usize;
        } else if (w as usize, h as usize) != (cache.width, cache.height) {
            return Err(TrainError::Data(format!(
                "episode {} frame {}: {w}x{h} but other frames are {}x{}",
                key.0, key.1, cache.width, cache.height
            )));
        }
        cache.index.insert(*key, i);
        cache.pixels.extend_from_slice(&px);
    }
    Ok(cache)
}

/// The vectors of `column` (`action`, `observation.state`) of every frame of `episodes`,
/// keyed by (episode row, frame index).
pub fn load_vectors(
    dataset: &Dataset,
    episodes: &HashSet<u64>,
    column: &str,
) -> Result<HashMap<(u64, u32), Vec<f32>>> {
    let mut out = HashMap::new();
    each_batch(dataset, &mut |file, batch, ep, fr| {
        let actions = batch
            .column_by_name(column)
            .and_then(|c| c.as_fixed_size_list_opt())
            .ok_or_else(|| {
                TrainError::Data(format!(
                    "{}: no {column} column (a fixed-size list); behaviour cloning needs it",
                    file.display()
                ))
            })?;
        let values = actions
            .values()
            .as_primitive_opt::<arrow_array::types::Float32Type>()
            .ok_or_else(|| {
                TrainError::Data(format!(
                    "{}: {column} values are not float32",
                    file.display()
                ))
            })?;
        let width = actions.value_length() as usize;
        for r in 0..batch.num_rows() {
            let e = ep.value(r) as u64;
            if episodes.contains(&e) && !actions.is_null(r) {
                let start = actions.value_offset_at(r);
                out.insert(
                    (e, fr.value(r) as u32),
                    values.values()[start..start + width].to_vec(),
                );
            }
        }
        Ok(())
    })?;
    Ok(out)
}

/// Per-component mean and standard deviation of `feature` from the dataset's
/// `meta/stats.json` (standard deviations below 1e-6 become 1, so constant components pass
/// through unscaled).
pub fn feature_norm(dataset: &Dataset, feature: &str) -> Result<(Vec<f32>, Vec<f32>)> {
    let path = dataset.root.join(grifdata_format::layout::STATS_PATH);
    let bad = |m: String| TrainError::Data(format!("{}: {m}", path.display()));
    let text = std::fs::read(&path).map_err(|e| bad(e.to_string()))?;
    let value: serde_json::Value = serde_json::from_slice(&text).map_err(|e| bad(e.to_string()))?;
    let stats = value
        .get(feature)
        .and_then(grifdata_format::StatsSummary::from_json)
        .ok_or_else(|| bad(format!("no statistics of {feature}; rewrite the dataset")))?;
    let mean = stats.mean.iter().map(|v| *v as f32).collect();
    let std = stats
        .std
        .iter()
        .map(|v| if *v < 1e-6 { 1.0 } else { *v as f32 })
        .collect();
    Ok((mean, std))
}

/// Augmentation of one (start, goal) pair: the same crop and colour change for both.
#[derive(Debug, Clone, Copy)]
pub struct Augment {
    /// Crop side as a share of the image side (sqrt of the area share 0.8-1).
    pub side: f32,
    /// Crop origin as a share of the free room, x.
    pub x: f32,
    /// Same, y.
    pub y: f32,
    /// Brightness factor.
    pub brightness: f32,
    /// Contrast factor.
    pub contrast: f32,
    /// Saturation factor.
    pub saturation: f32,
}

impl Augment {
    /// No change (evaluation).
    pub const NONE: Augment = Augment {
        side: 1.0,
        x: 0.0,
        y: 0.0,
        brightness: 1.0,
        contrast: 1.0,
        saturation: 1.0,
    };

    /// Random resized crop (area 0.8-1, square) and jitter of brightness, contrast and
    /// saturation by up to 20%.
    pub fn random(rng: &mut Rng) -> Self {
        Self::random_scaled(rng, 1.0)
    }

    /// [`Augment::random`] with every range scaled by `strength` (1: the default ranges;
    /// 2: crop area 0.6-1 and jitter by up to 40%; see [`augment_ranges`]).
    pub fn random_scaled(rng: &mut Rng, strength: f32) -> Self {
        // Written as the default's `0.8 + 0.2 u` and `0.8 + 0.4 u` at strength 1, so the
        // default draws stay the same values.
        let (area_min, jitter) = augment_ranges(strength);
        let area = (area_min + 0.2 * strength * rng.unit() as f32).clamp(0.25, 1.0);
        let mut j = || (1.0 - jitter + 2.0 * jitter * rng.unit() as f32).max(0.05);
        Augment {
            side: area.sqrt(),
            x: 0.0,
            y: 0.0,
            brightness: j(),
            contrast: j(),
            saturation: j(),
        }
        .with_origin(rng)
    }

    fn with_origin(mut self, rng: &mut Rng) -> Self {
        self.x = rng.unit() as f32;
        self.y = rng.unit() as f32;
        self
    }
}

/// Refuses an augmentation scale outside (0, 4] (at 4 the crop already takes a quarter of
/// the area); `train` and `train-policy` share the rule.
///
/// # Errors
/// [`grifdata_format::BadOption`] naming `augment_strength`.
pub fn check_augment_strength(
    strength: f32,
) -> std::result::Result<(), grifdata_format::BadOption> {
    if strength > 0.0 && strength <= 4.0 {
        return Ok(());
    }
    Err(grifdata_format::BadOption::new(
        "augment_strength",
        strength,
        "use a scale in (0, 4]: 1 is the default ranges (a crop of 0.8-1 of the area, jitter by up to 20%), 4 already crops to a quarter of the area",
    ))
}

/// The augmentation's ranges at `strength`: the crop's smallest share of the area and the
/// largest relative change of brightness, contrast and saturation (1: 0.8 and 0.2).
#[must_use]
pub fn augment_ranges(strength: f32) -> (f32, f32) {
    ((1.0 - 0.2 * strength).max(0.25), 0.2 * strength)
}

/// Writes `rgb` (`w x h`) cropped, resized to `size x size` (bilinear) and jittered into
/// `out` as 3 planes normalized to about [-1, 1], or with `norm = Some((mean, std))` per
/// channel as `(v / 255 - mean) / std` (CLIP's preprocessing).
#[allow(
    clippy::many_single_char_names,
    reason = "the names follow the math (n, d, k, w, x, dx)"
)]
pub fn render_input(
    rgb: &[u8],
    w: usize,
    h: usize,
    size: usize,
    aug: &Augment,
    norm: Option<([f32; 3], [f32; 3])>,
    out: &mut [f32],
) {
    let cw = aug.side * w as f32;
    let ch = aug.side * h as f32;
    let x0 = aug.x * (w as f32 - cw);
    let y0 = aug.y * (h as f32 - ch);
    let n = size * size;
    let mut plane = vec![0.0f32; 3 * n];
    // Source columns and weights, once per image instead of once per pixel (the same
    // arithmetic, so the same values: this loop was 17% of a training run's CPU).
    let cols: Vec<(usize, usize, f32)> = (0..size)
        .map(|ox| {
            let sx = (x0 + (ox as f32 + 0.5) * cw / size as f32 - 0.5).clamp(0.0, (w - 1) as f32);
            let ix = sx.floor() as usize;
            (ix * 3, (ix + 1).min(w - 1) * 3, sx.fract())
        })
        .collect();
    let (r, gb) = plane.split_at_mut(n);
    let (g, b) = gb.split_at_mut(n);
    let mut mean = 0.0f32;
    for oy in 0..size {
        let sy = (y0 + (oy as f32 + 0.5) * ch / size as f32 - 0.5).clamp(0.0, (h - 1) as f32);
        let (iy, fy) = (sy.floor() as usize, sy.fract());
        let iy1 = (iy + 1).min(h - 1);
        let (top, bottom) = (
            &rgb[iy * w * 3..(iy + 1) * w * 3],
            &rgb[iy1 * w * 3..(iy1 + 1) * w * 3],
        );
        let row = oy * size..(oy + 1) * size;
        let (r, g, b) = (&mut r[row.clone()], &mut g[row.clone()], &mut b[row]);
        for (ox, &(x, x1, fx)) in cols.iter().enumerate() {
            let mut px = [0.0f32; 3];
            for (c, p) in px.iter_mut().enumerate() {
                let a = f32::from(top[x + c]);
                let bb = f32::from(top[x1 + c]);
                let cc = f32::from(bottom[x + c]);
                let d = f32::from(bottom[x1 + c]);
                *p = (a * (1.0 - fx) + bb * fx) * (1.0 - fy) + (cc * (1.0 - fx) + d * fx) * fy;
                *p *= aug.brightness;
            }
            let gray = 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2];
            let v = px.map(|p| gray + (p - gray) * aug.saturation);
            (r[ox], g[ox], b[ox]) = (v[0], v[1], v[2]);
            mean += v[0];
            mean += v[1];
            mean += v[2];
        }
    }
    mean /= (3 * size * size) as f32;
    let contrast = |v: f32| (mean + (v - mean) * aug.contrast).clamp(0.0, 255.0);
    // One loop per normalization, so the choice is not made per value.
    match norm {
        None => {
            for (o, v) in out.iter_mut().zip(&plane) {
                *o = contrast(*v) / 127.5 - 1.0;
            }
        }
        Some((m, s)) => {
            let n = size * size;
            for (c, (o, p)) in out.chunks_mut(n).zip(plane.chunks(n)).enumerate().take(3) {
                for (o, v) in o.iter_mut().zip(p) {
                    *o = (contrast(*v) / 255.0 - m[c]) / s[c];
                }
            }
        }
    }
}

/// Renders the task input of a pair of `episode` (start frame `start`, goal frame `goal`) as
/// the image tower of `config` takes it (`input`), under augmentation `aug`, into `out`.
#[allow(clippy::too_many_arguments, reason = "shapes and outputs")]
pub(crate) fn write_image_input(
    frames: &FrameCache,
    episode: u64,
    start: u32,
    goal: u32,
    input: TaskInput,
    config: &ModelConfig,
    aug: &Augment,
    out: &mut [f32],
) -> Result<()> {
    let (size, norm) = (config.image_size, config.pixel_norm());
    let plane = 3 * size * size;
    let get = |f: u32| {
        frames.get(episode, f).ok_or_else(|| {
            TrainError::Data(format!("frame {f} of episode {episode} was not loaded"))
        })
    };
    match input {
        TaskInput::S0g => {
            render_input(
                get(start)?,
                frames.width,
                frames.height,
                size,
                aug,
                norm,
                &mut out[..plane],
            );
            render_input(
                get(goal)?,
                frames.width,
                frames.height,
                size,
                aug,
                norm,
                &mut out[plane..2 * plane],
            );
        }
        TaskInput::G => render_input(
            get(goal)?,
            frames.width,
            frames.height,
            size,
            aug,
            norm,
            &mut out[..plane],
        ),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaled_augmentation_keeps_the_default_draws_and_widens_the_ranges() {
        // The default draws are the values of the original formulas, bit for bit.
        for seed in 0..50 {
            let (mut a, mut b) = (Rng::new(seed, 1), Rng::new(seed, 1));
            let x = Augment::random(&mut a);
            let area = 0.8 + 0.2 * b.unit() as f32;
            let mut j = || 0.8 + 0.4 * b.unit() as f32;
            let (brightness, contrast, saturation) = (j(), j(), j());
            let origin = (b.unit() as f32, b.unit() as f32);
            assert_eq!(
                (x.side, x.x, x.y, x.brightness, x.contrast, x.saturation),
                (
                    area.sqrt(),
                    origin.0,
                    origin.1,
                    brightness,
                    contrast,
                    saturation
                )
            );
        }
        let (mut narrow, mut wide) = ((f32::MAX, 0.0f32), (f32::MAX, 0.0f32));
        let mut rng = Rng::new(7, 2);
        for _ in 0..2000 {
            let d = Augment::random(&mut rng);
            let s = Augment::random_scaled(&mut rng, 2.0);
            narrow = (narrow.0.min(d.side * d.side), narrow.1.max(d.brightness));
            wide = (wide.0.min(s.side * s.side), wide.1.max(s.brightness));
        }
        assert!(
            narrow.0 >= 0.8 - 1e-6 && narrow.1 <= 1.2 + 1e-6,
            "{narrow:?}"
        );
        assert!(wide.0 < 0.65 && wide.0 >= 0.6 - 1e-6, "{wide:?}");
        assert!(wide.1 > 1.35 && wide.1 <= 1.4 + 1e-6, "{wide:?}");
    }
}
