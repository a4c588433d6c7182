//! The embedded default provider: deterministic paraphrases from a lexicon of tabletop
//! verbs, objects, prepositions and locations, plus polite and imperative frames. No
//! network, same output on every machine; its items pass the same validation as an LLM's.

use sha2::{Digest, Sha256};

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
    ("in front of", &["ahead of", "before"]),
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
    ("turn", &["rotate", "twist"]),
    ("take", &["remove", "get"]),
    ("grab", &["pick up", "take"]),
    ("cup", &["mug"]),
    ("mug", &["cup"]),
    ("pot", &["saucepan", "pan"]),
    ("pan", &["skillet", "frying pan"]),
    ("towel", &["cloth", "rag"]),
    ("cloth", &["towel", "rag"]),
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

/// `n` paraphrases of `instruction`, deterministic, validated like LLM output. Returns
/// fewer only for instructions too short to vary (e.g. a single character).
#[must_use]
pub fn paraphrase(instruction: &str, n: usize) -> Vec<String> {
    let lower = instruction.trim().to_lowercase();
    let words: Vec<&str> = lower.split_whitespace().collect();
    let validator = Validator::new(instruction);
    let mut kept: Vec<String> = Vec::new();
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
        validator.extend(&mut kept, vec![candidate], n);
    }
    // Instructions the lexicon does not cover still get frames.
    for frame in &FRAMES[1..] {
        if kept.len() >= n {
            break;
        }
        validator.extend(&mut kept, vec![frame.replace("{}", &lower)], n);
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gives_n_valid_distinct_paraphrases_deterministically() {
        for instruction in [
            "put the red cup in the sink",
            "move the spoon to the left of the pot",
            "open the drawer",
            "fold the towel",
            "xyzzy",
        ] {
            let items = paraphrase(instruction, 5);
            assert_eq!(items.len(), 5, "{instruction}: {items:?}");
            assert_eq!(items, paraphrase(instruction, 5));
            let validator = Validator::new(instruction);
            for (i, item) in items.iter().enumerate() {
                assert!(validator.check(item, &items[..i]).is_ok(), "{item}");
            }
        }
        let items = paraphrase("put the red cup in the sink", 5);
        assert!(
            items
                .iter()
                .any(|i| i.contains("mug") || i.contains("basin") || i.contains("place")),
            "{items:?}"
        );
    }
}
