//! Feature statistics in LeRobot's shape: `min, max, mean, std, count, q01, q10, q50, q90, q99`.
//!
//! Two mergeable accumulators serve every feature:
//! - [`VectorStats`] for numeric vectors and scalars: exact count, min, max, mean and
//!   standard deviation (Chan's pooled update), and quantiles from a deterministic reservoir
//!   of [`RESERVOIR_CAPACITY`] values per component. Quantiles are exact while a feature has
//!   at most that many values and an unbiased sample estimate beyond, so memory stays flat
//!   however many frames a dataset has.
//! - [`ChannelHistogram`] for 8-bit RGB images: a 256-bin histogram per channel, which gives
//!   every statistic exactly (on the 0..1 scale) and merges by addition.

use serde_json::Value;

/// Values kept per component for quantiles.
pub const RESERVOIR_CAPACITY: usize = 100_000;
/// The quantiles LeRobot stores, with their key names.
pub const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];
/// Stat names in the order LeRobot writes them.
pub const STAT_NAMES: [&str; 10] = [
    "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
];

/// The statistics of one feature, one value per component (per channel for images).
#[derive(Debug, Clone, PartialEq)]
pub struct StatsSummary {
    /// Per-component minimum.
    pub min: Vec<f64>,
    /// Per-component maximum.
    pub max: Vec<f64>,
    /// Per-component mean.
    pub mean: Vec<f64>,
    /// Per-component population standard deviation.
    pub std: Vec<f64>,
    /// Number of values (frames) summarized.
    pub count: u64,
    /// Quantiles in the order of [`QUANTILES`], each per component.
    pub quantiles: [Vec<f64>; 5],
    /// True for images: JSON arrays are shaped `[3][1][1]`.
    pub is_image: bool,
}

impl StatsSummary {
    /// The per-component values of a stat by its LeRobot name (`count` excluded).
    #[must_use]
    pub fn get(&self, name: &str) -> Option<&[f64]> {
        match name {
            "min" => Some(&self.min),
            "max" => Some(&self.max),
            "mean" => Some(&self.mean),
            "std" => Some(&self.std),
            _ => QUANTILES
                .iter()
                .position(|(key, _)| *key == name)
                .map(|i| self.quantiles[i].as_slice()),
        }
    }

    /// The JSON object `stats.json` stores for this feature.
    #[must_use]
    pub fn to_json(&self) -> Value {
        let mut object = serde_json::Map::new();
        for name in STAT_NAMES {
            let value = if name == "count" {
                Value::from(vec![self.count])
            } else {
                let values = self.get(name).unwrap_or_default();
                shape_values(values, self.is_image)
            };
            object.insert(name.to_owned(), value);
        }
        Value::Object(object)
    }

    /// Parses one feature's object from `stats.json`; nested image arrays are flattened.
    #[must_use]
    pub fn from_json(value: &Value) -> Option<Self> {
        let flat = |name: &str| -> Option<Vec<f64>> {
            let mut out = Vec::new();
            flatten_numbers(value.get(name)?, &mut out)?;
            Some(out)
        };
        let is_image = value
            .get("mean")
            .and_then(Value::as_array)
            .and_then(|a| a.first())
            .is_some_and(Value::is_array);
        let count = flat("count")?.first().copied()? as u64;
        Some(Self {
            min: flat("min")?,
            max: flat("max")?,
            mean: flat("mean")?,
            std: flat("std")?,
            count,
            quantiles: [
                flat("q01")?,
                flat("q10")?,
                flat("q50")?,
                flat("q90")?,
                flat("q99")?,
            ],
            is_image,
        })
    }
}

fn shape_values(values: &[f64], is_image: bool) -> Value {
    if is_image {
        Value::Array(
            values
                .iter()
                .map(|v| Value::Array(vec![Value::Array(vec![Value::from(*v)])]))
                .collect(),
        )
    } else {
        Value::from(values.to_vec())
    }
}

fn flatten_numbers(value: &Value, out: &mut Vec<f64>) -> Option<()> {
    match value {
        Value::Array(items) => {
            for item in items {
                flatten_numbers(item, out)?;
            }
            Some(())
        }
        Value::Number(n) => {
            out.push(n.as_f64()?);
            Some(())
        }
        _ => None,
    }
}

/// Linear-interpolated quantile of sorted values (numpy's default method).
#[must_use]
pub fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    let position = q * (sorted.len() - 1) as f64;
    let lower = position.floor() as usize;
    let upper = (lower + 1).min(sorted.len() - 1);
    let fraction = position - lower as f64;
    sorted[lower] + fraction * (sorted[upper] - sorted[lower])
}

/// Mergeable statistics of a numeric feature with a fixed number of components.
#[derive(Debug, Clone)]
pub struct VectorStats {
    components: usize,
    count: u64,
    min: Vec<f64>,
    max: Vec<f64>,
    mean: Vec<f64>,
    sum_squared_deviations: Vec<f64>,
    /// Component-major: `reservoir[c]` holds sampled values of component `c`. Stored as f32
    /// (the dataset's own precision) to halve the bounded memory.
    reservoir: Vec<Vec<f32>>,
    seen_for_reservoir: u64,
    rng: crate::rng::Rng,
}

impl VectorStats {
    /// Empty statistics of a feature with `components` values per frame.
    #[must_use]
    pub fn new(components: usize) -> Self {
        Self {
            components,
            count: 0,
            min: vec![f64::INFINITY; components],
            max: vec![f64::NEG_INFINITY; components],
            mean: vec![0.0; components],
            sum_squared_deviations: vec![0.0; components],
            reservoir: vec![Vec::new(); components],
            seen_for_reservoir: 0,
            rng: crate::rng::Rng::new(0x6772_6966_6461_7461, 0),
        }
    }

    /// Adds one frame's values (`values.len() == components`).
    pub fn push(&mut self, values: &[f64]) {
        debug_assert_eq!(values.len(), self.components);
        self.count += 1;
        let n = self.count as f64;
        for (c, &v) in values.iter().enumerate() {
            self.min[c] = self.min[c].min(v);
            self.max[c] = self.max[c].max(v);
            let delta = v - self.mean[c];
            self.mean[c] += delta / n;
            self.sum_squared_deviations[c] += delta * (v - self.mean[c]);
        }
        self.sample(values);
    }

    fn sample(&mut self, values: &[f64]) {
        self.seen_for_reservoir += 1;
        if self.reservoir[0].len() < RESERVOIR_CAPACITY {
            for (c, &v) in values.iter().enumerate() {
                self.reservoir[c].push(v as f32);
            }
        } else {
            let slot = self.rng.below(self.seen_for_reservoir) as usize;
            if slot < RESERVOIR_CAPACITY {
                for (c, &v) in values.iter().enumerate() {
                    self.reservoir[c][slot] = v as f32;
                }
            }
        }
    }

    /// Folds another accumulator (e.g. one episode's) into this one.
    pub fn merge(&mut self, other: &Self) {
        debug_assert_eq!(other.components, self.components);
        if other.count == 0 {
            return;
        }
        let (n_a, n_b) = (self.count as f64, other.count as f64);
        let n = n_a + n_b;
        for c in 0..self.components {
            self.min[c] = self.min[c].min(other.min[c]);
            self.max[c] = self.max[c].max(other.max[c]);
            let delta = other.mean[c] - self.mean[c];
            self.mean[c] += delta * n_b / n;
            self.sum_squared_deviations[c] +=
                other.sum_squared_deviations[c] + delta * delta * n_a * n_b / n;
        }
        self.count += other.count;
        // The other side's sample stands for all of its values when it saw no more than
        // the capacity, which is the case for single episodes.
        let rows = other.reservoir[0].len();
        let mut row = vec![0.0; self.components];
        for r in 0..rows {
            for (c, slot) in row.iter_mut().enumerate() {
                *slot = f64::from(other.reservoir[c][r]);
            }
            self.sample(&row);
        }
    }

    /// The LeRobot statistics of everything pushed so far.
    #[must_use]
    pub fn summary(&self) -> StatsSummary {
        let components = self.components;
        let finite = |v: &Vec<f64>| -> Vec<f64> {
            v.iter()
                .map(|x| if x.is_finite() { *x } else { 0.0 })
                .collect()
        };
        let std = self
            .sum_squared_deviations
            .iter()
            .map(|s| {
                if self.count == 0 {
                    0.0
                } else {
                    (s / self.count as f64).max(0.0).sqrt()
                }
            })
            .collect();
        let mut quantiles: [Vec<f64>; 5] = Default::default();
        for c in 0..components {
            let mut sorted: Vec<f64> = self.reservoir[c].iter().map(|v| f64::from(*v)).collect();
            sorted.sort_by(f64::total_cmp);
            for (i, (_, q)) in QUANTILES.iter().enumerate() {
                quantiles[i].push(quantile_sorted(&sorted, *q));
            }
        }
        StatsSummary {
            min: finite(&self.min),
            max: finite(&self.max),
            mean: self.mean.clone(),
            std,
            count: self.count,
            quantiles,
            is_image: false,
        }
    }
}

/// The accumulator a feature needs: a histogram for images, [`VectorStats`] otherwise.
#[derive(Debug, Clone)]
pub enum FeatureStats {
    /// An 8-bit RGB image feature.
    Image(Box<ChannelHistogram>),
    /// A numeric vector or scalar feature.
    Vector(VectorStats),
}

impl FeatureStats {
    /// Empty statistics for `feature`.
    #[must_use]
    pub fn for_feature(feature: &crate::info::Feature) -> Self {
        if feature.is_visual() {
            Self::Image(Box::default())
        } else {
            Self::Vector(VectorStats::new(feature.components()))
        }
    }

    /// Folds another accumulator of the same kind into this one.
    pub fn merge(&mut self, other: &Self) {
        match (self, other) {
            (Self::Image(a), Self::Image(b)) => a.merge(b),
            (Self::Vector(a), Self::Vector(b)) => a.merge(b),
            _ => debug_assert!(false, "accumulator kinds differ"),
        }
    }

    /// The LeRobot statistics of everything folded in.
    #[must_use]
    pub fn summary(&self) -> StatsSummary {
        match self {
            Self::Image(h) => h.summary(),
            Self::Vector(v) => v.summary(),
        }
    }
}

/// Per-channel 256-bin histograms of 8-bit RGB pixels, plus the number of images.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelHistogram {
    /// `bins[channel][value]` = number of pixels.
    pub bins: [[u64; 256]; 3],
    /// Number of images folded in (the `count` LeRobot reports).
    pub images: u64,
}

impl Default for ChannelHistogram {
    fn default() -> Self {
        Self {
            bins: [[0; 256]; 3],
            images: 0,
        }
    }
}

impl ChannelHistogram {
    /// Histogram of one interleaved RGB8 image.
    #[must_use]
    pub fn of_rgb(rgb: &[u8]) -> Self {
        let mut histogram = Self::default();
        // Counting into u32 bins first keeps the inner loop cheap.
        let mut bins = [[0_u32; 256]; 3];
        for pixel in rgb.chunks_exact(3) {
            bins[0][pixel[0] as usize] += 1;
            bins[1][pixel[1] as usize] += 1;
            bins[2][pixel[2] as usize] += 1;
        }
        for (channel, channel_bins) in bins.iter().enumerate() {
            for (value, &n) in channel_bins.iter().enumerate() {
                histogram.bins[channel][value] = u64::from(n);
            }
        }
        histogram.images = 1;
        histogram
    }

    /// Adds another histogram.
    pub fn merge(&mut self, other: &Self) {
        for channel in 0..3 {
            for value in 0..256 {
                self.bins[channel][value] += other.bins[channel][value];
            }
        }
        self.images += other.images;
    }

    /// Statistics per channel on the 0..1 scale.
    #[must_use]
    pub fn summary(&self) -> StatsSummary {
        let mut summary = StatsSummary {
            min: Vec::new(),
            max: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            count: self.images,
            quantiles: Default::default(),
            is_image: true,
        };
        for bins in &self.bins {
            let total: u64 = bins.iter().sum();
            let scale = |v: usize| v as f64 / 255.0;
            if total == 0 {
                for values in [
                    &mut summary.min,
                    &mut summary.max,
                    &mut summary.mean,
                    &mut summary.std,
                ] {
                    values.push(0.0);
                }
                for q in &mut summary.quantiles {
                    q.push(0.0);
                }
                continue;
            }
            let min = bins.iter().position(|&n| n > 0).unwrap_or(0);
            let max = bins.iter().rposition(|&n| n > 0).unwrap_or(0);
            let mean = bins
                .iter()
                .enumerate()
                .map(|(v, &n)| scale(v) * n as f64)
                .sum::<f64>()
                / total as f64;
            let variance = bins
                .iter()
                .enumerate()
                .map(|(v, &n)| (scale(v) - mean).powi(2) * n as f64)
                .sum::<f64>()
                / total as f64;
            summary.min.push(scale(min));
            summary.max.push(scale(max));
            summary.mean.push(mean);
            summary.std.push(variance.sqrt());
            for (i, (_, q)) in QUANTILES.iter().enumerate() {
                summary.quantiles[i].push(histogram_quantile(bins, total, *q) / 255.0);
            }
        }
        summary
    }
}

/// The value at rank `q * (total - 1)` of the sorted pixel values, linearly interpolated.
fn histogram_quantile(bins: &[u64; 256], total: u64, q: f64) -> f64 {
    let position = q * (total - 1) as f64;
    let lower_rank = position.floor() as u64;
    let fraction = position - lower_rank as f64;
    let value_at = |rank: u64| -> f64 {
        let mut cumulative = 0;
        for (value, &n) in bins.iter().enumerate() {
            cumulative += n;
            if cumulative > rank {
                return value as f64;
            }
        }
        255.0
    };
    let lower = value_at(lower_rank);
    let upper = value_at((lower_rank + 1).min(total - 1));
    lower + fraction * (upper - lower)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vector_stats_match_direct_computation() {
        let values: Vec<f64> = (0..101).map(f64::from).collect();
        let mut stats = VectorStats::new(1);
        for v in &values {
            stats.push(&[*v]);
        }
        let s = stats.summary();
        assert_eq!(s.count, 101);
        assert_eq!(s.min, vec![0.0]);
        assert_eq!(s.max, vec![100.0]);
        assert!((s.mean[0] - 50.0).abs() < 1e-12);
        let variance = values.iter().map(|v| (v - 50.0).powi(2)).sum::<f64>() / 101.0;
        assert!((s.std[0] - variance.sqrt()).abs() < 1e-9);
        assert!((s.quantiles[0][0] - 1.0).abs() < 1e-12);
        assert!((s.quantiles[2][0] - 50.0).abs() < 1e-12);
        assert!((s.quantiles[4][0] - 99.0).abs() < 1e-12);
    }

    #[test]
    fn merging_episodes_equals_one_pass() {
        let mut whole = VectorStats::new(2);
        let mut merged = VectorStats::new(2);
        for episode in 0..5 {
            let mut part = VectorStats::new(2);
            for frame in 0..(7 + episode) {
                let row = [
                    f64::from(episode) * 3.0 + f64::from(frame),
                    -f64::from(frame),
                ];
                whole.push(&row);
                part.push(&row);
            }
            merged.merge(&part);
        }
        let (a, b) = (whole.summary(), merged.summary());
        assert_eq!(a.count, b.count);
        for c in 0..2 {
            assert!((a.mean[c] - b.mean[c]).abs() < 1e-9);
            assert!((a.std[c] - b.std[c]).abs() < 1e-9);
            assert!((a.quantiles[2][c] - b.quantiles[2][c]).abs() < 1e-12);
        }
    }

    #[test]
    fn reservoir_bounds_memory_and_estimates_quantiles() {
        let mut stats = VectorStats::new(1);
        let n = RESERVOIR_CAPACITY * 3;
        for i in 0..n {
            stats.push(&[i as f64 / n as f64]);
        }
        assert_eq!(stats.reservoir[0].len(), RESERVOIR_CAPACITY);
        let s = stats.summary();
        assert!((s.quantiles[2][0] - 0.5).abs() < 0.01, "{:?}", s.quantiles);
        assert!((s.quantiles[4][0] - 0.99).abs() < 0.01);
    }

    #[test]
    fn histogram_stats_are_exact() {
        // Two pixels: (0, 255, 51) and (255, 255, 102).
        let rgb = [0, 255, 51, 255, 255, 102];
        let s = ChannelHistogram::of_rgb(&rgb).summary();
        assert_eq!(s.count, 1);
        assert_eq!(s.min, vec![0.0, 1.0, 0.2]);
        assert_eq!(s.max, vec![1.0, 1.0, 0.4]);
        assert!((s.mean[0] - 0.5).abs() < 1e-12);
        assert!((s.std[0] - 0.5).abs() < 1e-12);
        assert!((s.quantiles[2][2] - 0.3).abs() < 1e-12);
    }

    #[test]
    fn json_round_trip_keeps_image_shape() {
        let s = ChannelHistogram::of_rgb(&[10, 20, 30]).summary();
        let json = s.to_json();
        assert!(json["mean"][0][0][0].is_number());
        assert_eq!(json["count"], serde_json::json!([1]));
        assert_eq!(StatsSummary::from_json(&json).unwrap(), s);
    }
}
