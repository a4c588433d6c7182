//! `grifdata split`: the held-out evaluation set and nested annotation budgets.
//!
//! Rules (also in ARCHITECTURE.md):
//! - Every unit (an episode, or a whole scene / instruction with `--holdout-by`) gets
//!   `u = hash(seed, "holdout", unit)` in [0, 1). A labeled unit is held out when
//!   `u < holdout_fraction`; so an episode's assignment depends only on its stable id and the
//!   seed, and appending episodes never moves an existing one. Stratification: a scene that
//!   has labels but no held-out episode under the threshold gives up its lowest-`u` one
//!   (when it has at least two labeled episodes).
//! - Only labeled episodes are held out; the held-out set is the same for every budget.
//! - Labeled training episodes are ordered by `v = hash(seed, "budget", episode id)`; budget
//!   `B` keeps the first `B`, so budgets are nested by construction. A labeled episode
//!   outside a budget is unlabeled for that budget.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use std::path::{Path, PathBuf};

use grifdata_format::splits::{SPLITS_PATH, SplitParams, SplitRow, SplitTable, write_splits};
use grifdata_format::{BadOption, Dataset, ExistingOutput, FormatError, Manifest, SplitSummary};
use sha2::{Digest, Sha256};

/// A split that cannot be made.
#[derive(Debug, thiserror::Error)]
pub enum SplitError {
    /// Data that cannot be split; the message states the counts and a fix.
    #[error("{0}")]
    Invalid(String),
    /// An option whose value cannot work with this dataset.
    #[error("{0}")]
    Option(#[from] BadOption),
    /// The dataset has no grifdata manifest, so no stable episode ids to split by.
    #[error(
        "the dataset has no grifdata manifest (no stable episode ids to split by); ingest its sources with grifdata ({path})"
    )]
    NoManifest {
        /// The dataset root.
        path: PathBuf,
    },
    /// The dataset has a split and replacing it was not asked for.
    #[error(
        "the dataset already has a split ({SPLITS_PATH}); replacing it changes which episodes are held out ({path})"
    )]
    AlreadySplit {
        /// The dataset root.
        path: PathBuf,
    },
    /// Reading or writing the dataset failed.
    #[error(transparent)]
    Format(#[from] FormatError),
}

/// What to hold out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldoutBy {
    /// Single episodes, stratified by scene.
    Episode,
    /// Whole scenes.
    Scene,
    /// Whole instruction strings.
    Instruction,
}

impl HoldoutBy {
    /// Its name in files.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Episode => "episode",
            Self::Scene => "scene",
            Self::Instruction => "instruction",
        }
    }
}

/// How many labeled episodes to hold out.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HoldoutSize {
    /// Sized from the dataset: see [`default_holdout`].
    Default,
    /// About this many (the threshold is `count / labeled`).
    Count(u64),
    /// This share of labeled units.
    Fraction(f64),
}

/// Options.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitOptions {
    /// Held-out size.
    pub holdout: HoldoutSize,
    /// Budgets; `None` sizes them from the dataset ([`default_budgets`]).
    pub budgets: Option<Vec<u64>>,
    /// Seed.
    pub seed: u64,
    /// Unit of holding out.
    pub by: HoldoutBy,
}

/// Default held-out count for `labeled` labeled episodes: 256 (a full retrieval batch) when
/// there are at least 1,280 labels, a fifth of them beyond that, and a fifth (at least one,
/// leaving most for training) for small datasets.
#[must_use]
pub fn default_holdout(labeled: u64) -> u64 {
    if labeled >= 1280 {
        (labeled / 5).max(256)
    } else {
        (labeled / 5).max(1).min(labeled.saturating_sub(1))
    }
}

/// Default budgets for a pool of `pool` labeled training episodes: the paper's 700, 500,
/// 300, 100 when the pool allows, else the pool and about 70%, 40% and 15% of it.
#[must_use]
pub fn default_budgets(pool: u64) -> Vec<u64> {
    if pool >= 700 {
        return vec![700, 500, 300, 100];
    }
    let mut out: Vec<u64> = [1.0, 0.7, 0.4, 0.15]
        .iter()
        .map(|f| ((pool as f64 * f).round() as u64).max(1))
        .collect();
    out.dedup();
    out
}

fn unit_hash(seed: u64, salt: &str, unit: &str) -> f64 {
    let mut h = Sha256::new();
    h.update(seed.to_le_bytes());
    h.update(salt.as_bytes());
    h.update([0]);
    h.update(unit.as_bytes());
    let d = h.finalize();
    let mut bytes = [0_u8; 8];
    bytes.copy_from_slice(&d[..8]);
    (u64::from_le_bytes(bytes) >> 11) as f64 / (1_u64 << 53) as f64
}

/// What `split` reports besides the table.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitReport {
    /// Labeled episodes in all.
    pub labeled: u64,
    /// Held out.
    pub heldout: u64,
    /// Labeled training pool.
    pub pool: u64,
    /// Distinct held-out instructions.
    pub heldout_instructions: u64,
    /// Of which also a training instruction (exact string).
    pub overlapping_instructions: u64,
    /// Held-out count per scene (`-` for none).
    pub heldout_per_scene: BTreeMap<String, u64>,
}

/// The scene an episode is counted under: its scene id, or "-" when it has none.
fn scene_key(e: &grifdata_format::EpisodeRecord) -> String {
    e.provenance.scene_id.clone().unwrap_or_else(|| "-".into())
}

/// Makes the split of the dataset described by `manifest`.
#[allow(
    clippy::too_many_lines,
    reason = "the rules of the module docs, in order"
)]
pub fn split(
    manifest: &Manifest,
    options: &SplitOptions,
) -> Result<(SplitTable, SplitReport), SplitError> {
    let episodes = &manifest.episodes;
    let labeled_count = episodes
        .iter()
        .filter(|e| e.provenance.instruction.is_some())
        .count() as u64;
    if labeled_count == 0 {
        return Err(SplitError::Invalid(format!(
            "the dataset has no labeled episodes ({} episodes, all unlabeled): a split needs annotations; ingest labeled data",
            episodes.len()
        )));
    }
    let unit_of = |i: usize| -> String {
        let e = &episodes[i];
        match options.by {
            HoldoutBy::Episode => e.provenance.episode_id.clone(),
            HoldoutBy::Scene => scene_key(e),
            HoldoutBy::Instruction => e.provenance.instruction.clone().unwrap_or_default(),
        }
    };
    let labeled: Vec<usize> = (0..episodes.len())
        .filter(|&i| episodes[i].provenance.instruction.is_some())
        .collect();
    let units: BTreeSet<String> = labeled.iter().map(|&i| unit_of(i)).collect();
    let fraction = match options.holdout {
        HoldoutSize::Fraction(f) => f,
        HoldoutSize::Count(n) => n as f64 / labeled_count as f64,
        HoldoutSize::Default => default_holdout(labeled_count) as f64 / labeled_count as f64,
    };
    if !(fraction > 0.0 && fraction < 1.0) {
        let problem = format!(
            "a held-out share of {fraction:.3} of {labeled_count} labeled episodes leaves no {}; hold out between 1 and {} episodes, a share in (0, 1)",
            if fraction >= 1.0 {
                "training labels"
            } else {
                "evaluation set"
            },
            labeled_count.saturating_sub(1)
        );
        return Err(match options.holdout {
            HoldoutSize::Count(n) => BadOption::new("holdout", n, problem),
            HoldoutSize::Fraction(f) => BadOption::new("holdout_fraction", f, problem),
            HoldoutSize::Default => BadOption::new("holdout", "default", problem),
        }
        .into());
    }
    let mut held_units: BTreeSet<String> = units
        .iter()
        .filter(|u| unit_hash(options.seed, "holdout", u) < fraction)
        .cloned()
        .collect();
    if options.by == HoldoutBy::Episode {
        // Every scene with labels is represented.
        let mut by_scene: BTreeMap<String, Vec<usize>> = BTreeMap::new();
        for &i in &labeled {
            by_scene.entry(scene_key(&episodes[i])).or_default().push(i);
        }
        for members in by_scene.values() {
            let has = members.iter().any(|&i| held_units.contains(&unit_of(i)));
            if !has
                && members.len() >= 2
                && let Some(&best) = members.iter().min_by(|&&a, &&b| {
                    unit_hash(options.seed, "holdout", &unit_of(a)).total_cmp(&unit_hash(
                        options.seed,
                        "holdout",
                        &unit_of(b),
                    ))
                })
            {
                held_units.insert(unit_of(best));
            }
        }
    }
    let heldout =
        |i: usize| episodes[i].provenance.instruction.is_some() && held_units.contains(&unit_of(i));
    let mut pool: Vec<usize> = labeled.iter().copied().filter(|&i| !heldout(i)).collect();
    if pool.is_empty() {
        let problem = format!(
            "holding out {} units leaves no labeled training episodes (of {labeled_count} labeled); hold out fewer",
            held_units.len()
        );
        return Err(match options.holdout {
            HoldoutSize::Fraction(f) => BadOption::new("holdout_fraction", f, problem),
            HoldoutSize::Count(n) => BadOption::new("holdout", n, problem),
            HoldoutSize::Default => BadOption::new("holdout", "default", problem),
        }
        .into());
    }
    pool.sort_by(|&a, &b| {
        unit_hash(options.seed, "budget", &episodes[a].provenance.episode_id)
            .total_cmp(&unit_hash(
                options.seed,
                "budget",
                &episodes[b].provenance.episode_id,
            ))
            .then(
                episodes[a]
                    .provenance
                    .episode_id
                    .cmp(&episodes[b].provenance.episode_id),
            )
    });
    let n_pool = pool.len() as u64;
    let n_held = labeled.iter().filter(|&&i| heldout(i)).count() as u64;
    let budgets = options
        .budgets
        .clone()
        .unwrap_or_else(|| default_budgets(n_pool));
    let list = |b: &[u64]| b.iter().map(u64::to_string).collect::<Vec<_>>().join(",");
    if budgets.is_empty() || budgets.contains(&0) {
        return Err(BadOption::new(
            "budgets",
            list(&budgets),
            "budgets must be positive counts, e.g. 700,500,300,100",
        )
        .into());
    }
    if budgets.windows(2).any(|w| w[0] <= w[1]) {
        return Err(BadOption::new(
            "budgets",
            list(&budgets),
            format!(
                "budgets must be strictly descending without duplicates, e.g. {}",
                list(&default_budgets(n_pool))
            ),
        )
        .into());
    }
    if budgets[0] > n_pool {
        return Err(BadOption::new(
            "budgets",
            list(&budgets),
            format!(
                "budget {} exceeds the {n_pool} labeled training episodes ({labeled_count} labeled, {n_held} held out); use budgets up to {n_pool}, e.g. {}, or hold out fewer",
                budgets[0],
                list(&default_budgets(n_pool))
            ),
        )
        .into());
    }
    let rank: HashMap<usize, usize> = pool.iter().enumerate().map(|(r, &i)| (i, r)).collect();
    let rows: Vec<SplitRow> = (0..episodes.len())
        .map(|i| {
            let e = &episodes[i];
            SplitRow {
                episode_index: e.episode_index,
                episode_id: e.provenance.episode_id.clone(),
                labeled: e.provenance.instruction.is_some(),
                heldout: heldout(i),
                in_budget: budgets
                    .iter()
                    .map(|b| rank.get(&i).is_some_and(|r| (*r as u64) < *b))
                    .collect(),
            }
        })
        .collect();
    let train_instructions: BTreeSet<&str> = pool
        .iter()
        .filter_map(|&i| episodes[i].provenance.instruction.as_deref())
        .collect();
    let held_instructions: BTreeSet<&str> = labeled
        .iter()
        .filter(|&&i| heldout(i))
        .filter_map(|&i| episodes[i].provenance.instruction.as_deref())
        .collect();
    let mut per_scene = BTreeMap::new();
    for &i in labeled.iter().filter(|&&i| heldout(i)) {
        *per_scene.entry(scene_key(&episodes[i])).or_insert(0) += 1;
    }
    let report = SplitReport {
        labeled: labeled_count,
        heldout: n_held,
        pool: n_pool,
        heldout_instructions: held_instructions.len() as u64,
        overlapping_instructions: held_instructions.intersection(&train_instructions).count()
            as u64,
        heldout_per_scene: per_scene,
    };
    let params = SplitParams {
        seed: options.seed,
        holdout_by: options.by.name().to_owned(),
        holdout_fraction: fraction,
        budgets,
    };
    Ok((SplitTable { params, rows }, report))
}

/// Splits the dataset at `root` and records the split: writes `meta/grif/splits.parquet` and
/// the split's summary in the manifest. With [`ExistingOutput::Refuse`] a dataset that
/// already has a split is left as it is ([`SplitError::AlreadySplit`]).
pub fn apply(
    root: &Path,
    options: &SplitOptions,
    existing: ExistingOutput,
) -> Result<(SplitTable, SplitReport), SplitError> {
    let dataset = Dataset::open(root)?;
    let Some(mut manifest) = dataset.manifest else {
        return Err(SplitError::NoManifest {
            path: root.to_path_buf(),
        });
    };
    if existing == ExistingOutput::Refuse && root.join(SPLITS_PATH).exists() {
        return Err(SplitError::AlreadySplit {
            path: root.to_path_buf(),
        });
    }
    let (table, report) = split(&manifest, options)?;
    write_splits(root, &table)?;
    manifest.split = Some(SplitSummary {
        seed: table.params.seed,
        holdout_by: table.params.holdout_by.clone(),
        holdout_fraction: table.params.holdout_fraction,
        labeled: report.labeled,
        heldout: report.heldout,
        train_labeled: report.pool,
        budgets: table.params.budgets.clone(),
        heldout_instructions: report.heldout_instructions,
        overlapping_instructions: report.overlapping_instructions,
    });
    manifest.write(root)?;
    Ok((table, report))
}
