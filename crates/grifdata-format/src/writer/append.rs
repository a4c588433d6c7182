//! Appending ([`DatasetWriter::append`]): a writer that takes over an existing dataset, its
//! Parquet files hard-linked into the staging directory, its tasks, sources and episode
//! records, and its running statistics (from the stored image histograms, or by decoding).

use std::path::Path;

use indexmap::IndexMap;

use super::{DatasetConfig, DatasetWriter, EPISODES_PART, ExistingOutput, write_json_line};
use crate::error::{FormatError, IoContext, Result};
use crate::layout;
use crate::stats::{ChannelHistogram, FeatureStats};

impl DatasetWriter {
    /// Opens the complete dataset at `target` for appending: new episodes follow the existing
    /// ones, task indices and sources are kept, and statistics cover old and new frames. The
    /// dataset at `target` is replaced only when [`finish`](Self::finish) succeeds.
    pub fn append(target: &Path) -> Result<Self> {
        let dataset = crate::reader::Dataset::open(target)?;
        let Some(manifest) = dataset.manifest.clone() else {
            return Err(FormatError::Invalid {
                message: "has no meta/grif/manifest.json (it was not written by grifdata), so \
                          new episodes cannot be checked against the old ones; write a new \
                          dataset instead"
                    .into(),
                path: target.to_path_buf(),
            });
        };
        let config = DatasetConfig::from_info(&dataset.info).map_err(|problem| {
            FormatError::ForeignLayout {
                purpose: "appended to",
                problem,
                path: target.to_path_buf(),
            }
        })?;
        let mut writer = Self::create(target, config, ExistingOutput::Replace)?;
        writer.adopt(&dataset, &manifest)?;
        Ok(writer)
    }

    /// Takes over the files, totals, tasks and provenance of `dataset`.
    fn adopt(
        &mut self,
        dataset: &crate::reader::Dataset,
        manifest: &crate::manifest::Manifest,
    ) -> Result<()> {
        let root = &dataset.root;
        let rewritten = [
            layout::INFO_PATH,
            layout::STATS_PATH,
            layout::TASKS_PATH,
            layout::MANIFEST_PATH,
            layout::IMAGE_HISTOGRAMS_PATH,
            // New episodes invalidate the split; `grifdata split` makes it again, and
            // existing episodes keep their assignment (it hashes their stable ids).
            crate::splits::SPLITS_PATH,
        ];
        link_tree(root, &self.staging, Path::new(""), &rewritten)?;
        let last_position = |dir: &Path| -> Result<Option<(u64, u64)>> {
            Ok(crate::reader::list_chunked_files(dir)?
                .iter()
                .filter_map(|p| layout::chunk_position(p))
                .max())
        };
        if let Some((chunk, file)) = last_position(&root.join("data"))? {
            self.next_data_position =
                layout::next_file_position(chunk, file, self.config.chunks_size);
        }
        if let Some((chunk, file)) = last_position(&root.join("meta/episodes"))? {
            self.next_episodes_position =
                layout::next_file_position(chunk, file, self.config.chunks_size);
        }
        self.data_files = dataset.data_files()?.len() as u64;
        for (index, task) in dataset.tasks.iter().enumerate() {
            self.tasks.insert(task.clone(), index as u64);
        }
        for source in &manifest.sources {
            self.add_source(source)?;
        }
        self.shard.clone_from(&manifest.shard);
        for record in &manifest.episodes {
            write_json_line(
                &mut self.episodes_part,
                record,
                &self.staging.join(EPISODES_PART),
            )?;
        }
        self.total_episodes = dataset.episodes.len() as u64;
        self.total_frames = dataset.episodes.iter().map(|e| e.length).sum();
        self.adopt_stats(dataset)
    }

    /// Rebuilds the running statistics of the existing frames: numeric features by reading their
    /// columns again (cheap), images from the stored histograms (or, without them, by decoding).
    fn adopt_stats(&mut self, dataset: &crate::reader::Dataset) -> Result<()> {
        let histograms = read_image_histograms(&dataset.root)?;
        let names: Vec<String> = self.features.keys().cloned().collect();
        let mut decode_images = false;
        for (name, total) in names.iter().zip(self.totals.iter_mut()) {
            if let FeatureStats::Image(histogram) = total {
                match histograms.get(name) {
                    Some(stored) => **histogram = stored.clone(),
                    None => decode_images = true,
                }
            }
        }
        for path in dataset.data_files()? {
            for batch in dataset.frames(&path, 1024)? {
                let batch = batch.map_err(|cause| FormatError::Arrow {
                    path: path.clone(),
                    cause,
                })?;
                for (name, total) in names.iter().zip(self.totals.iter_mut()) {
                    let Some(column) = batch.column_by_name(name) else {
                        continue;
                    };
                    match total {
                        FeatureStats::Vector(stats) => {
                            crate::validate::accumulate_numeric(column.as_ref(), stats);
                        }
                        FeatureStats::Image(histogram)
                            if decode_images && !histograms.contains_key(name) =>
                        {
                            accumulate_images(column.as_ref(), histogram, &path)?;
                        }
                        FeatureStats::Image(_) => {}
                    }
                }
            }
        }
        Ok(())
    }
}

/// Hard-links every file under `from/relative` into `to/relative` (copying where links are not
/// supported), except the `skip` paths, which the writer rewrites.
fn link_tree(from: &Path, to: &Path, relative: &Path, skip: &[&str]) -> Result<()> {
    let dir = from.join(relative);
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .io_context("list", &dir)?
        .filter_map(std::result::Result::ok)
        .collect();
    entries.sort_by_key(std::fs::DirEntry::file_name);
    for entry in entries {
        let name = entry.file_name();
        let rel = relative.join(&name);
        let rel_text = rel.to_string_lossy().replace('\\', "/");
        if skip.contains(&rel_text.as_str()) || name == layout::INCOMPLETE_MARKER {
            continue;
        }
        let source = from.join(&rel);
        let target = to.join(&rel);
        if entry.file_type().io_context("inspect", &source)?.is_dir() {
            std::fs::create_dir_all(&target).io_context("create directory", &target)?;
            link_tree(from, to, &rel, skip)?;
        } else if std::fs::hard_link(&source, &target).is_err() {
            std::fs::copy(&source, &target).io_context("copy", &source)?;
        }
    }
    Ok(())
}

/// The image histograms the dataset at `root` stored when it was written; empty when it has
/// none (written by an older grifdata), and skipping entries it cannot read.
fn read_image_histograms(root: &Path) -> Result<IndexMap<String, ChannelHistogram>> {
    let path = root.join(layout::IMAGE_HISTOGRAMS_PATH);
    let mut out = IndexMap::new();
    let Ok(bytes) = std::fs::read(&path) else {
        return Ok(out);
    };
    let value: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|cause| FormatError::Json {
            path: path.clone(),
            cause,
        })?;
    let Some(object) = value.as_object() else {
        return Ok(out);
    };
    for (name, entry) in object {
        let mut histogram = ChannelHistogram {
            images: entry
                .get("images")
                .and_then(serde_json::Value::as_u64)
                .unwrap_or(0),
            ..Default::default()
        };
        let Some(channels) = entry.get("bins").and_then(serde_json::Value::as_array) else {
            continue;
        };
        if channels.len() != 3 {
            continue;
        }
        for (channel, bins) in channels.iter().enumerate() {
            for (value, n) in bins.as_array().into_iter().flatten().take(256).enumerate() {
                histogram.bins[channel][value] = n.as_u64().unwrap_or(0);
            }
        }
        out.insert(name.clone(), histogram);
    }
    Ok(out)
}

/// Decodes every frame of an image column into `histogram`.
fn accumulate_images(
    column: &dyn arrow_array::Array,
    histogram: &mut ChannelHistogram,
    path: &Path,
) -> Result<()> {
    let Some(bytes) = crate::schema::image_bytes(column) else {
        return Ok(());
    };
    for frame in bytes.iter().flatten() {
        let decoded = crate::image::decode_rgb(frame).map_err(|e| FormatError::Invalid {
            message: format!("holds an undecodable image: {e}"),
            path: path.to_path_buf(),
        })?;
        histogram.merge(&ChannelHistogram::of_rgb(decoded.as_raw()));
    }
    Ok(())
}
