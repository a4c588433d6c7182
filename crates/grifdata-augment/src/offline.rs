//! The embedded default provider: deterministic paraphrases from a lexicon of tabletop
//! verbs, objects, prepositions and locations, plus polite and imperative frames. No
//! network, same output on every machine; its items pass the same validation as an LLM's,
//! the meaning check included: a substitute the dataset's vocabulary does not accept (a
//! `pan` for a `pot`, a `cube` for a `block` in a dataset that has both) is never kept.

use sha2::{Digest, Sha256};

use crate::meaning::{Rejection, Vocabulary};
use crate::parse::Validator;

/// Model name recorded for this provider.
pub const OFFLINE_MODEL: &str = "lexicon-v1";

/// Phrases and their substitutes, longest phrases first so they win over their parts.
const LEXICON: &[(&str, &[&str])] = &[
    (
        "to the left of",
        &["left of", "on the left side of", "to the left side of"],
    ),
    (
        "to the right of",
        &["right of", "on the right side of", "to the right side of"],
    ),
    ("in front of", &["ahead of", "just in front of"]),
    ("cutting board", &["chopping board", "board"]),
    ("knock over", &["tip over", "topple", "knock down"]),
    ("pick up", &["grab", "lift", "take"]),
    ("take out", &["remove", "pull out", "get out"]),
    ("turn over", &["flip", "overturn"]),
    ("next to", &["beside", "by", "alongside"]),
    ("out of", &["from", "out from"]),
    ("on top of", &["onto", "on"]),
    ("put", &["place", "set", "move", "drop"]),
    ("place", &["put", "set", "position"]),
    ("move", &["shift", "slide", "bring"]),
    ("push", &["shove", "slide", "nudge"]),
    ("open", &["pull open", "swing open"]),
    ("close", &["shut", "push closed"]),
    ("sweep", &["brush", "wipe"]),
    ("fold", &["fold up", "double over"]),
    ("unfold", &["spread out", "lay flat"]),
    ("flip", &["turn over", "overturn"]),
    ("stack", &["pile", "set"]),
    ("take", &["remove", "get"]),
    ("grab", &["pick up", "take"]),
    ("pot", &["saucepan", "pan"]),
    ("pan", &["skillet", "frying pan"]),
    ("cloth", &["rag"]),
    ("sink", &["basin", "washbasin"]),
    ("block", &["cube", "brick"]),
    ("plate", &["dish"]),
    ("knob", &["dial", "switch"]),
    ("stove", &["cooktop", "hob"]),
    ("shelf", &["rack", "ledge"]),
    ("table", &["counter", "tabletop"]),
    ("left", &["left-hand"]),
    ("right", &["right-hand"]),
    ("into", &["in", "inside"]),
    ("onto", &["on", "on top of"]),
    ("in", &["into", "inside"]),
    ("on", &["onto", "on top of"]),
];

/// Sentence frames around the (possibly rewritten) instruction.
const FRAMES: &[&str] = &[
    "{}",
    "please {}",
    "{}, please",
    "can you {}",
    "go ahead and {}",
    "I want you to {}",
    "try to {}",
    "now {}",
    "your task is to {}",
];

fn seed(instruction: &str, variant: u64) -> u64 {
    let digest = Sha256::new()
        .chain_update(instruction.as_bytes())
        .chain_update(variant.to_le_bytes())
        .finalize();
    u64::from_le_bytes([
        digest[0], digest[1], digest[2], digest[3], digest[4], digest[5], digest[6], digest[7],
    ])
}

/// Rewrites `words` with substitutes chosen by `pick`; returns the new words.
fn substitute(words: &[&str], pick: &mut impl FnMut(usize) -> Option<usize>) -> Vec<String> {
    let mut out = Vec::new();
    let mut i = 0;
    'outer: while i < words.len() {
        for (phrase, substitutes) in LEXICON {
            let parts: Vec<&str> = phrase.split(' ').collect();
            if words.len() >= i + parts.len() && words[i..i + parts.len()] == parts[..] {
                match pick(substitutes.len()) {
                    Some(choice) => out.extend(substitutes[choice].split(' ').map(str::to_owned)),
                    None => out.extend(parts.iter().map(|p| (*p).to_owned())),
                }
                i += parts.len();
                continue 'outer;
            }
        }
        out.push(words[i].to_owned());
        i += 1;
    }
    out
}

/// What the offline provider made of one instruction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Paraphrased {
    /// Kept paraphrases, at most `n`.
    pub kept: Vec<String>,
    /// Candidates generated and checked.
    pub candidates: u64,
    /// Candidates rejected, with the reason.
    pub rejected: Vec<(String, Rejection)>,
}

/// `n` paraphrases of `instruction`, deterministic, validated like LLM output under
/// `vocabulary` (adapted to the dataset). Returns fewer when the lexicon and the frames
/// cannot vary the instruction without changing its meaning.
#[must_use]
pub fn paraphrase(instruction: &str, n: usize, vocabulary: &Vocabulary) -> Paraphrased {
    let lower = instruction.trim().to_lowercase();
    let words: Vec<&str> = lower.split_whitespace().collect();
    let validator = Validator::new(instruction, vocabulary);
    let mut kept: Vec<String> = Vec::new();
    let mut rejected = Vec::new();
    let mut candidates = 0;
    for variant in 0..(n as u64 * 12).max(24) {
        if kept.len() >= n {
            break;
        }
        let mut state = seed(&lower, variant);
        let mut next = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            state >> 33
        };
        // Early variants change one or two phrases; later ones also add a frame.
        let rewritten = substitute(&words, &mut |choices| {
            (next() % 3 != 0).then(|| (next() % choices as u64) as usize)
        })
        .join(" ");
        let frame = if variant < 4 {
            FRAMES[0]
        } else {
            FRAMES[(next() % FRAMES.len() as u64) as usize]
        };
        let candidate = frame.replace("{}", &rewritten);
        candidates += 1;
        rejected.extend(validator.extend(&mut kept, vec![candidate], n));
    }
    // Instructions the lexicon does not cover still get frames.
    for frame in &FRAMES[1..] {
        if kept.len() >= n {
            break;
        }
        candidates += 1;
        rejected.extend(validator.extend(&mut kept, vec![frame.replace("{}", &lower)], n));
    }
    // The generator's own repeats are no finding; the report counts each distinct
    // meaning-changing candidate once.
    rejected.retain(|(_, why)| !matches!(why, Rejection::Duplicate | Rejection::SameAsOriginal));
    rejected.sort_by(|a, b| a.0.cmp(&b.0));
    rejected.dedup_by(|a, b| a.0 == b.0);
    Paraphrased {
        kept,
        candidates,
        rejected,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gives_n_valid_distinct_paraphrases_deterministically() {
        let vocabulary = Vocabulary::embedded();
        for instruction in [
            "put the red cup in the sink",
            "move the spoon to the left of the pot",
            "open the drawer",
            "fold the towel",
        ] {
            let items = paraphrase(instruction, 5, &vocabulary).kept;
            assert_eq!(items.len(), 5, "{instruction}: {items:?}");
            assert_eq!(items, paraphrase(instruction, 5, &vocabulary).kept);
            let validator = Validator::new(instruction, &vocabulary);
            for (i, item) in items.iter().enumerate() {
                assert!(validator.check(item, &items[..i]).is_ok(), "{item}");
            }
        }
        let items = paraphrase("put the red cup in the sink", 5, &vocabulary).kept;
        assert!(
            items
                .iter()
                .any(|i| i.contains("basin") || i.contains("place")),
            "{items:?}"
        );
    }

    #[test]
    fn never_swaps_nouns_the_dataset_distinguishes() {
        // The synthetic world has a cup and a mug, a towel and a cloth, a pot (no pan).
        let vocabulary = Vocabulary::embedded().for_dataset([
            "move the blue plate next to the blue cup",
            "stack the white mug on the purple block",
            "fold the towel",
            "unfold the cloth",
            "flip the pot upside down",
        ]);
        for (instruction, never) in [
            ("move the blue plate next to the blue cup", "mug"),
            ("stack the white mug on the purple block", "cup"),
            ("fold the towel", "cloth"),
            ("unfold the cloth", "towel"),
            ("flip the pot upside down", "pan"),
        ] {
            let made = paraphrase(instruction, 5, &vocabulary);
            assert!(!made.kept.is_empty(), "{instruction}");
            for item in &made.kept {
                assert!(
                    !item.split(' ').any(|w| w == never),
                    "{instruction:?} became {item:?}"
                );
            }
        }
    }
}
