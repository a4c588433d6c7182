//! The episode path: an episode's checks ([`EpisodeError`]), its frames as one row group of the
//! current data file, its row of the LeRobot episode table (buffered, written a row group at a
//! time), and its manifest record.

use std::sync::Arc;

use arrow_array::{
    ArrayRef, BinaryArray, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Schema};
use indexmap::IndexMap;
use parquet::basic::Compression;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use super::{DatasetWriter, EPISODES_PART, EpisodeData, OpenParquet, write_json_line};
use crate::error::{EpisodeError, FormatError, Result};
use crate::info::Feature;
use crate::layout::{self, columns};
use crate::manifest::{EpisodeProvenance, EpisodeRecord};
use crate::schema::{self, LIST_ELEMENT};
use crate::stats::{FeatureStats, STAT_NAMES, StatsSummary};

/// Provenance of an episode handed to the writer: its manifest record
/// ([`EpisodeRecord`]) without the index and length, which the writer assigns. Its `source`
/// is an index [`DatasetWriter::add_source`] returned.
pub type EpisodeMeta = EpisodeProvenance;

/// An episode's row of the episode table, kept until its row group is written.
pub(super) struct EpisodeRow {
    episode_index: u64,
    task: String,
    length: u64,
    data_chunk_index: u64,
    data_file_index: u64,
    from_index: u64,
    stats: Vec<StatsSummary>,
}

impl DatasetWriter {
    /// Appends one episode.
    ///
    /// # Errors
    /// A bad episode, or a failed write ([`FormatError::NoSpace`] when the disk is full).
    pub fn write_episode(&mut self, episode: &EpisodeData) -> Result<()> {
        self.write_episode_rows(episode)
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    /// The episode's length in frames, when it fits the dataset.
    fn check_episode(&self, episode: &EpisodeData) -> Result<u64, EpisodeError> {
        let state_dim = self.config.state_names.len();
        let action_dim = self.config.action_names.len();
        if episode.states.is_empty() {
            return Err(EpisodeError::NoFrames);
        }
        if !episode.states.len().is_multiple_of(state_dim) {
            return Err(EpisodeError::PartialState {
                values: episode.states.len(),
                state_dim,
            });
        }
        let length = episode.states.len() / state_dim;
        if episode.actions.len() != length * action_dim {
            return Err(EpisodeError::ActionCount {
                values: episode.actions.len(),
                length,
                action_dim,
            });
        }
        if episode.images.len() != self.config.cameras.len() {
            return Err(EpisodeError::CameraCount {
                streams: episode.images.len(),
                cameras: self.config.cameras.len(),
            });
        }
        for (camera, frames) in self.config.cameras.iter().zip(&episode.images) {
            if frames.len() != length {
                return Err(EpisodeError::CameraFrames {
                    camera: camera.name.clone(),
                    frames: frames.len(),
                    length,
                });
            }
            if let Some(bad) = frames
                .iter()
                .position(|f| f.width_px != camera.width_px || f.height_px != camera.height_px)
            {
                return Err(EpisodeError::FrameSize {
                    camera: camera.name.clone(),
                    frame: bad,
                    width_px: frames[bad].width_px,
                    height_px: frames[bad].height_px,
                    declared_width_px: camera.width_px,
                    declared_height_px: camera.height_px,
                });
            }
        }
        if episode
            .states
            .iter()
            .chain(&episode.actions)
            .any(|v| !v.is_finite())
        {
            return Err(EpisodeError::NotFinite);
        }
        if episode.meta.source >= self.source_count {
            return Err(EpisodeError::UnknownSource {
                index: episode.meta.source,
            });
        }
        Ok(length as u64)
    }

    fn write_episode_rows(&mut self, episode: &EpisodeData) -> Result<()> {
        let length = self
            .check_episode(episode)
            .map_err(|problem| FormatError::BadEpisode {
                episode_id: episode.meta.episode_id.clone(),
                problem,
            })?;
        let task = episode
            .meta
            .instruction
            .clone()
            .unwrap_or_else(|| layout::UNLABELED_TASK.to_owned());
        let next_task = self.tasks.len() as u64;
        let task_index = *self.tasks.entry(task.clone()).or_insert(next_task);
        let episode_index = self.total_episodes;
        let from_index = self.total_frames;

        let (batch, episode_stats) =
            self.episode_batch(episode, length, episode_index, from_index, task_index)?;
        if self.data.is_none() {
            let (chunk, file) = self.next_data_position;
            self.data = Some(OpenParquet::create(
                &self.staging,
                layout::data_file(chunk, file),
                chunk,
                file,
                self.data_schema.clone(),
                self.data_properties(),
            )?);
            self.data_files += 1;
        }
        let Some(data) = self.data.as_mut() else {
            unreachable!("opened above")
        };
        data.write_row_group(&batch)?;
        let (data_chunk_index, data_file_index) = (data.chunk_index, data.file_index);
        if data.writer.bytes_written() as u64 >= self.config.data_file_size_mb * 1_000_000 {
            self.roll_data_file()?;
        }

        for (total, part) in self.totals.iter_mut().zip(&episode_stats) {
            total.merge(part);
        }
        self.pending_rows.push(EpisodeRow {
            episode_index,
            task,
            length,
            data_chunk_index,
            data_file_index,
            from_index,
            stats: episode_stats.iter().map(FeatureStats::summary).collect(),
        });
        if self.pending_rows.len() >= layout::EPISODES_PER_ROW_GROUP {
            self.flush_episode_rows()?;
        }
        let record = EpisodeRecord {
            episode_index,
            provenance: episode.meta.clone(),
            length,
        };
        write_json_line(
            &mut self.episodes_part,
            &record,
            &self.staging.join(EPISODES_PART),
        )?;
        self.total_episodes += 1;
        self.total_frames += length;
        Ok(())
    }

    fn data_properties(&self) -> WriterProperties {
        let mut builder = WriterProperties::builder().set_compression(Compression::SNAPPY);
        for camera in &self.config.cameras {
            let bytes = ColumnPath::new(vec![
                format!("{}{}", columns::IMAGE_PREFIX, camera.name),
                "bytes".to_owned(),
            ]);
            // Encoded frames never repeat, and min/max of JPEG bytes help no query: a
            // dictionary attempt and statistics would only cost time and memory.
            builder = builder
                .set_column_dictionary_enabled(bytes.clone(), false)
                .set_column_statistics_enabled(bytes, EnabledStatistics::None);
        }
        builder.build()
    }

    /// Closes the current data file, if one is open; the next episode starts a new one.
    pub(super) fn roll_data_file(&mut self) -> Result<()> {
        if let Some(data) = self.data.take() {
            self.next_data_position = layout::next_file_position(
                data.chunk_index,
                data.file_index,
                self.config.chunks_size,
            );
            data.close()?;
        }
        Ok(())
    }

    fn episode_batch(
        &self,
        episode: &EpisodeData,
        length: u64,
        episode_index: u64,
        from_index: u64,
        task_index: u64,
    ) -> Result<(RecordBatch, Vec<FeatureStats>)> {
        let n = length as usize;
        let fps = self.config.fps;
        let mut stats: Vec<FeatureStats> = self
            .features
            .values()
            .map(FeatureStats::for_feature)
            .collect();
        let mut columns: Vec<ArrayRef> = Vec::with_capacity(self.features.len());
        let mut stat_slot = 0;
        for frames in &episode.images {
            let bytes = BinaryArray::from_iter_values(frames.iter().map(|f| f.bytes.as_slice()));
            let paths = StringArray::new_null(n);
            columns.push(Arc::new(StructArray::new(
                schema::image_struct_fields(),
                vec![Arc::new(bytes), Arc::new(paths)],
                None,
            )));
            if let FeatureStats::Image(histogram) = &mut stats[stat_slot] {
                for frame in frames {
                    histogram.merge(&frame.histogram);
                }
            }
            stat_slot += 1;
        }
        for values in [&episode.states, &episode.actions] {
            let dim = values.len() / n;
            columns.push(Arc::new(FixedSizeListArray::new(
                Arc::new(Field::new(LIST_ELEMENT, DataType::Float32, true)),
                dim as i32,
                Arc::new(Float32Array::from(values.clone())),
                None,
            )));
            if let FeatureStats::Vector(v) = &mut stats[stat_slot] {
                let mut row = vec![0.0; dim];
                for frame in values.chunks_exact(dim) {
                    for (slot, value) in row.iter_mut().zip(frame) {
                        *slot = f64::from(*value);
                    }
                    v.push(&row);
                }
            }
            stat_slot += 1;
        }
        let done: Vec<bool> = (0..n).map(|i| i + 1 == n).collect();
        let timestamps: Vec<f32> = (0..n).map(|i| i as f32 / fps as f32).collect();
        let frame_index: Vec<i64> = (0..n as i64).collect();
        let index: Vec<i64> = (0..n as i64).map(|i| i + from_index as i64).collect();
        let scalar_columns: [(ArrayRef, Vec<f64>); 6] = [
            (
                Arc::new(BooleanArray::from(done.clone())),
                done.iter().map(|d| f64::from(u8::from(*d))).collect(),
            ),
            (
                Arc::new(Float32Array::from(timestamps.clone())),
                timestamps.iter().map(|t| f64::from(*t)).collect(),
            ),
            (
                Arc::new(Int64Array::from(frame_index.clone())),
                frame_index.iter().map(|v| *v as f64).collect(),
            ),
            (
                Arc::new(Int64Array::from(vec![episode_index as i64; n])),
                vec![episode_index as f64; n],
            ),
            (
                Arc::new(Int64Array::from(index.clone())),
                index.iter().map(|v| *v as f64).collect(),
            ),
            (
                Arc::new(Int64Array::from(vec![task_index as i64; n])),
                vec![task_index as f64; n],
            ),
        ];
        for (column, values) in scalar_columns {
            columns.push(column);
            if let FeatureStats::Vector(v) = &mut stats[stat_slot] {
                for value in values {
                    v.push(&[value]);
                }
            }
            stat_slot += 1;
        }
        let batch = RecordBatch::try_new(self.data_schema.clone(), columns).map_err(|cause| {
            FormatError::Arrow {
                path: self.staging.clone(),
                cause,
            }
        })?;
        Ok((batch, stats))
    }

    /// Writes the buffered episode-table rows as one row group, opening an episodes file
    /// first if none is open and closing it once it is full.
    pub(super) fn flush_episode_rows(&mut self) -> Result<()> {
        if self.pending_rows.is_empty() {
            return Ok(());
        }
        if self.episodes.is_none() {
            let (chunk, file) = self.next_episodes_position;
            let properties = WriterProperties::builder()
                .set_compression(Compression::SNAPPY)
                .build();
            self.episodes = Some(OpenParquet::create(
                &self.staging,
                layout::episodes_file(chunk, file),
                chunk,
                file,
                self.episodes_schema.clone(),
                properties,
            )?);
        }
        let Some(episodes) = self.episodes.as_mut() else {
            unreachable!("opened above")
        };
        let rows = std::mem::take(&mut self.pending_rows);
        let batch = episode_rows_batch(
            &rows,
            &self.features,
            &self.episodes_schema,
            (episodes.chunk_index, episodes.file_index),
        )
        .map_err(|cause| FormatError::Arrow {
            path: episodes.path.clone(),
            cause,
        })?;
        episodes.write_row_group(&batch)?;
        let rows_in_file = episodes
            .writer
            .flushed_row_groups()
            .iter()
            .map(parquet::file::metadata::RowGroupMetaData::num_rows)
            .sum::<i64>();
        if (rows_in_file as u64 >= layout::EPISODES_PER_FILE
            || episodes.writer.bytes_written() as u64 >= self.config.data_file_size_mb * 1_000_000)
            && let Some(done) = self.episodes.take()
        {
            self.next_episodes_position = layout::next_file_position(
                done.chunk_index,
                done.file_index,
                self.config.chunks_size,
            );
            done.close()?;
        }
        Ok(())
    }
}

/// The episode-table rows as a batch of the episodes file at `(meta_chunk, meta_file)`.
fn episode_rows_batch(
    rows: &[EpisodeRow],
    features: &IndexMap<String, Feature>,
    schema: &Arc<Schema>,
    (meta_chunk, meta_file): (u64, u64),
) -> Result<RecordBatch, arrow_schema::ArrowError> {
    let int_column = |f: &dyn Fn(&EpisodeRow) -> u64| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| f(r) as i64),
        ))
    };
    let tasks = schema::list_array(
        DataType::Utf8,
        &vec![1; rows.len()],
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.task.as_str()),
        )),
    );
    let mut columns: Vec<ArrayRef> = vec![
        int_column(&|r| r.episode_index),
        Arc::new(tasks),
        int_column(&|r| r.length),
        int_column(&|r| r.data_chunk_index),
        int_column(&|r| r.data_file_index),
        int_column(&|r| r.from_index),
        int_column(&|r| r.from_index + r.length),
    ];
    for (feature_slot, feature) in features.values().enumerate() {
        let summaries: Vec<&StatsSummary> = rows.iter().map(|r| &r.stats[feature_slot]).collect();
        for stat in STAT_NAMES {
            columns.push(schema::stat_column(&summaries, stat, feature.is_visual()));
        }
    }
    columns.push(int_column(&|_| meta_chunk));
    columns.push(int_column(&|_| meta_file));
    RecordBatch::try_new(schema.clone(), columns)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{EncodedImage, ImageCodec};
    use crate::manifest::{SourceFormat, SourceKind, SourceRange, SourceRecord};
    use crate::{CameraSpec, DatasetConfig, ExistingOutput};

    fn episode(frames: usize, source: u64) -> EpisodeData {
        let frame = EncodedImage::encode_rgb(&[7; 8 * 6 * 3], 8, 6, ImageCodec::Png).unwrap();
        EpisodeData {
            meta: EpisodeMeta {
                episode_id: "e".into(),
                source,
                range: SourceRange::Whole,
                source_kind: SourceKind::Synthetic,
                scene_id: None,
                instruction: None,
                instruction_variants: Vec::new(),
            },
            states: vec![0.5; frames * 7],
            actions: vec![0.5; frames * 7],
            images: vec![vec![frame; frames]],
        }
    }

    #[test]
    fn episodes_that_do_not_fit_are_refused_with_a_typed_reason() {
        let dir = tempfile::tempdir().unwrap();
        let camera = CameraSpec {
            name: "front".into(),
            width_px: 8,
            height_px: 6,
        };
        let config = DatasetConfig::new(5, vec![camera]);
        let mut writer =
            DatasetWriter::create(&dir.path().join("ds"), config, ExistingOutput::Refuse).unwrap();
        let source = writer
            .add_source(&SourceRecord {
                path: "generated".into(),
                content_hash: crate::content_hash(b""),
                size_bytes: 0,
                format: SourceFormat::Generated,
                order: None,
            })
            .unwrap();
        assert_eq!(writer.check_episode(&episode(3, source)), Ok(3));
        let refused = |change: &dyn Fn(&mut EpisodeData)| {
            let mut bad = episode(3, source);
            change(&mut bad);
            writer.check_episode(&bad).unwrap_err()
        };
        assert_eq!(refused(&|e| e.states.clear()), EpisodeError::NoFrames);
        assert_eq!(
            refused(&|e| e.states.truncate(20)),
            EpisodeError::PartialState {
                values: 20,
                state_dim: 7
            }
        );
        let error = refused(&|e| e.actions.truncate(14));
        assert_eq!(
            error.to_string(),
            "14 action values for 3 frames of 7-D actions"
        );
        assert_eq!(
            refused(&|e| e.images.clear()),
            EpisodeError::CameraCount {
                streams: 0,
                cameras: 1
            }
        );
        assert_eq!(
            refused(&|e| e.states[2] = f32::INFINITY),
            EpisodeError::NotFinite
        );
        let error = refused(&|e| e.meta.source = 4);
        assert_eq!(error, EpisodeError::UnknownSource { index: 4 });
        assert_eq!(
            error.to_string(),
            "source 4 was never added (add_source first)"
        );
    }
}
