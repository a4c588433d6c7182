//! What [`DatasetWriter::finish`] writes once the last episode is in: `meta/tasks.parquet`,
//! `meta/stats.json` and grifdata's image histograms, `meta/info.json`, and the manifest
//! assembled from the part files; then the staged dataset is renamed into place.

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::PathBuf;
use std::sync::Arc;

use arrow_array::{Int64Array, RecordBatch, StringArray};
use indexmap::IndexMap;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use super::{DatasetWriter, EPISODES_PART, OpenParquet, SOURCES_PART, WriteSummary};
use crate::error::{FormatError, IoContext, Result};
use crate::info::{Info, to_json_indent4};
use crate::layout;
use crate::manifest::MANIFEST_FORMAT_VERSION;
use crate::schema;
use crate::stats::FeatureStats;

impl DatasetWriter {
    /// Completes the dataset and moves it into place. Until this returns, `target` is untouched.
    ///
    /// # Errors
    /// A failed write ([`FormatError::NoSpace`] when the disk is full); the target is then
    /// as it was.
    pub fn finish(mut self) -> Result<WriteSummary> {
        self.complete()
            .map_err(|e| e.or_no_space(&self.target, &self.staging))
    }

    fn complete(&mut self) -> Result<WriteSummary> {
        self.roll_data_file()?;
        self.flush_episode_rows()?;
        if let Some(episodes) = self.episodes.take() {
            episodes.close()?;
        }
        self.write_tasks()?;
        self.write_stats()?;
        self.write_image_histograms()?;
        self.write_info()?;
        self.write_manifest()?;
        self.publish()?;
        Ok(WriteSummary {
            path: self.target.clone(),
            episodes: self.total_episodes,
            frames: self.total_frames,
            tasks: self.tasks.len() as u64,
            data_files: self.data_files,
        })
    }

    fn write_tasks(&self) -> Result<()> {
        let path = self.staging.join(layout::TASKS_PATH);
        let schema = Arc::new(schema::tasks_schema());
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from_iter_values(
                    self.tasks.values().map(|i| *i as i64),
                )),
                Arc::new(StringArray::from_iter_values(self.tasks.keys())),
            ],
        )
        .map_err(|cause| FormatError::Arrow {
            path: path.clone(),
            cause,
        })?;
        let properties = WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build();
        let mut file = OpenParquet::create(
            &self.staging,
            PathBuf::from(layout::TASKS_PATH),
            0,
            0,
            schema,
            properties,
        )?;
        file.write_row_group(&batch)?;
        file.close()
    }

    fn write_image_histograms(&self) -> Result<()> {
        let mut object = serde_json::Map::new();
        for (name, total) in self.features.keys().zip(&self.totals) {
            if let FeatureStats::Image(histogram) = total {
                object.insert(
                    name.clone(),
                    serde_json::json!({
                        "images": histogram.images,
                        "bins": histogram.bins.iter().map(|c| c.to_vec()).collect::<Vec<_>>(),
                    }),
                );
            }
        }
        let path = self.staging.join(layout::IMAGE_HISTOGRAMS_PATH);
        std::fs::write(
            &path,
            serde_json::to_vec(&serde_json::Value::Object(object)).unwrap_or_default(),
        )
        .io_context("write", &path)
    }

    fn write_stats(&self) -> Result<()> {
        let mut object = serde_json::Map::new();
        for (name, total) in self.features.keys().zip(&self.totals) {
            object.insert(name.clone(), total.summary().to_json());
        }
        let path = self.staging.join(layout::STATS_PATH);
        std::fs::write(&path, to_json_indent4(&serde_json::Value::Object(object)))
            .io_context("write", &path)
    }

    fn write_info(&self) -> Result<()> {
        let info = Info {
            codebase_version: layout::CODEBASE_VERSION.to_owned(),
            robot_type: self.config.robot_type.clone(),
            total_episodes: self.total_episodes,
            total_frames: self.total_frames,
            total_tasks: self.tasks.len() as u64,
            chunks_size: self.config.chunks_size,
            data_files_size_in_mb: self.config.data_file_size_mb,
            video_files_size_in_mb: layout::DEFAULT_VIDEO_FILES_SIZE_MB,
            fps: self.config.fps,
            splits: IndexMap::from([("train".to_owned(), format!("0:{}", self.total_episodes))]),
            data_path: layout::DATA_PATH_TEMPLATE.to_owned(),
            video_path: None,
            features: self.features.clone(),
        };
        let path = self.staging.join(layout::INFO_PATH);
        std::fs::write(&path, info.to_json_bytes()).io_context("write", &path)
    }

    /// Streams the part files into one JSON document without loading them.
    fn write_manifest(&mut self) -> Result<()> {
        let sources_path = self.staging.join(SOURCES_PART);
        let episodes_path = self.staging.join(EPISODES_PART);
        self.sources_part
            .flush()
            .io_context("flush", &sources_path)?;
        self.episodes_part
            .flush()
            .io_context("flush", &episodes_path)?;
        let path = self.staging.join(layout::MANIFEST_PATH);
        let mut out = BufWriter::new(File::create(&path).io_context("create", &path)?);
        let header = format!(
            "{{\n  \"format_version\": {MANIFEST_FORMAT_VERSION},\n  \"grifdata_version\": {},\n",
            serde_json::Value::from(env!("CARGO_PKG_VERSION"))
        );
        let shard = self
            .shard
            .as_ref()
            .map(|s| {
                serde_json::to_string(s).map_err(|cause| FormatError::Json {
                    path: path.clone(),
                    cause,
                })
            })
            .transpose()?;
        let mut body = || -> std::io::Result<()> {
            out.write_all(header.as_bytes())?;
            for (key, part, last) in [
                ("sources", &sources_path, false),
                ("episodes", &episodes_path, shard.is_none()),
            ] {
                write!(out, "  \"{key}\": [")?;
                let reader = BufReader::new(File::open(part)?);
                for (i, line) in reader.lines().enumerate() {
                    let separator = if i == 0 { "\n    " } else { ",\n    " };
                    write!(out, "{separator}{}", line?)?;
                }
                write!(out, "\n  ]{}\n", if last { "" } else { "," })?;
            }
            if let Some(shard) = &shard {
                writeln!(out, "  \"shard\": {shard}")?;
            }
            out.write_all(b"}\n")?;
            out.flush()?;
            out.get_ref().sync_all()
        };
        body().io_context("write", &path)?;
        std::fs::remove_file(&sources_path).io_context("remove", &sources_path)?;
        std::fs::remove_file(&episodes_path).io_context("remove", &episodes_path)
    }
}
