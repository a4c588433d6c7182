//! The meaning check: does a candidate paraphrase still describe the same task?
//!
//! A paraphrase is a training label, so a candidate that flips a direction, changes a colour
//! or loses an object teaches the wrong task and nothing downstream can tell. Every candidate
//! of every provider passes [`MeaningCheck::check`] before it is kept:
//!
//! - *Grounded words are kept.* Colours, directions and spatial relations, numbers and
//!   object nouns of the original each appear in the candidate (a form of the same concept
//!   of the [`Vocabulary`]), and the candidate adds none the original lacks.
//! - *The action is kept.* Every action of the original (an `[actions]` entry: "knock
//!   over", "tip over" and "topple" are one) is said by a verb of the candidate, and every
//!   verb of the candidate says one of the original's actions: "take the cup" is another
//!   task than "knock over the cup".
//! - *Antonyms are caught* (left/right, open/close, on/off, ...).
//! - *It is language*: words, not markup, numbering residue, identifiers or commentary.
//! - *Every word is known*: a function word, a verb, a vocabulary word or a word of the
//!   dataset's instructions; else "unknown content word" (conservative on purpose).
//!
//! The vocabulary is a TOML file (`prompts/vocabulary.toml` is embedded; `--vocabulary`
//! replaces it). [`Vocabulary::for_dataset`] adapts it to a dataset: two synonyms the
//! dataset's instructions both use are different objects there, and nouns of the dataset the
//! file lacks are objects too.

mod reading;
mod rejection;
#[cfg(test)]
mod tests;
mod vocabulary;

use std::collections::BTreeSet;

use reading::Reading;
pub use rejection::{Category, Rejection};
#[allow(
    unused_imports,
    reason = "the path `meaning::DEFAULT_VOCABULARY` is kept from before the split; outside \
              `vocabulary` only the tests use it"
)]
pub use vocabulary::DEFAULT_VOCABULARY;
use vocabulary::tokens;
pub use vocabulary::{Vocabulary, VocabularyError};

/// The meaning check for one original instruction. It borrows the run's vocabulary: one
/// check is made per instruction, so copying the vocabulary into each would copy it
/// thousands of times.
#[derive(Debug, Clone)]
pub struct MeaningCheck<'a> {
    original: Reading,
    original_words: String,
    vocabulary: &'a Vocabulary,
}

impl<'a> MeaningCheck<'a> {
    /// The check of candidates for `original` under `vocabulary` (adapted to the dataset).
    #[must_use]
    pub fn new(original: &str, vocabulary: &'a Vocabulary) -> Self {
        Self {
            original: Reading::of(vocabulary, original),
            original_words: tokens(original).join(" "),
            vocabulary,
        }
    }

    /// Checks the language and meaning rules of the module docs; the first broken rule is
    /// the reason.
    pub fn check(&self, candidate: &str) -> std::result::Result<(), Rejection> {
        self.check_form(candidate)?;
        self.check_meaning(candidate)
    }

    /// The language rules alone: words, not markup, identifiers, commentary or numbering.
    pub fn check_form(&self, candidate: &str) -> std::result::Result<(), Rejection> {
        check_language(candidate, &self.original_words)
    }

    /// The meaning rules alone: commentary words, unknown words, antonyms, grounded words.
    pub fn check_meaning(&self, candidate: &str) -> std::result::Result<(), Rejection> {
        let reading = Reading::of(self.vocabulary, candidate);
        if let Some(word) = reading.meta.first() {
            return Err(Rejection::Commentary { word: word.clone() });
        }
        if let Some(word) = reading.unknown.first() {
            return Err(Rejection::UnknownWord { word: word.clone() });
        }
        for [a, b] in self.vocabulary.antonyms() {
            for (had, flipped) in [(a, b), (b, a)] {
                if self.original.antonym_words.contains(had)
                    && !self.original.antonym_words.contains(flipped)
                    && reading.antonym_words.contains(flipped)
                {
                    return Err(Rejection::Antonym {
                        original: had.replace('_', " "),
                        candidate: flipped.replace('_', " "),
                    });
                }
            }
        }
        for ((category, id), word) in &self.original.concepts {
            let kept = reading.concepts.contains_key(&(*category, id.clone()));
            // A phrase that may mean several concepts keeps each of them.
            let kept_ambiguously = reading
                .grounded
                .iter()
                .any(|(_, c, ids)| c == category && ids.contains(id));
            if !kept && !kept_ambiguously {
                return Err(Rejection::Missing {
                    category: *category,
                    word: word.clone(),
                });
            }
        }
        for (phrase, category, ids) in &reading.grounded {
            if !ids.iter().any(|id| {
                self.original
                    .concepts
                    .contains_key(&(*category, id.clone()))
            }) {
                return Err(Rejection::Added {
                    category: *category,
                    word: phrase.clone(),
                });
            }
        }
        self.check_structure(&reading)?;
        self.check_actions(&reading)
    }

    /// Every verb of the candidate says an action of the original, and every action of the
    /// original is said. An original without a verb ("the cup in the sink") has no action
    /// to keep.
    fn check_actions(&self, reading: &Reading) -> std::result::Result<(), Rejection> {
        let Some((first, _)) = self.original.actions.first() else {
            return Ok(());
        };
        let original: BTreeSet<&String> = self
            .original
            .actions
            .iter()
            .flat_map(|(_, ids)| ids)
            .collect();
        for (verb, ids) in &reading.actions {
            if !ids.iter().any(|id| original.contains(id)) {
                return Err(Rejection::ActionChanged {
                    original: first.clone(),
                    candidate: verb.clone(),
                });
            }
        }
        for (verb, ids) in &self.original.actions {
            let said = reading
                .actions
                .iter()
                .any(|(_, said)| said.iter().any(|id| ids.contains(id)));
            if !said {
                return Err(Rejection::ActionLost { verb: verb.clone() });
            }
        }
        Ok(())
    }

    /// An imperative, each grounded word and action said once, the objects in their order
    /// with their colours.
    fn check_structure(&self, reading: &Reading) -> std::result::Result<(), Rejection> {
        if self.original.imperative && !reading.imperative
            || reading.verb_as_noun && !self.original.verb_as_noun
        {
            return Err(Rejection::NotAnInstruction);
        }
        for (key, count) in &reading.mentions {
            let allowed = self.original.mentions.get(key).copied().unwrap_or(0);
            if *count > allowed.max(1) {
                return Err(Rejection::Repeated {
                    category: key.0,
                    word: reading.concepts[key].clone(),
                });
            }
        }
        let stem = |v: &str| v.split(' ').next().unwrap_or(v).to_owned();
        for (i, (verb, _)) in reading.actions.iter().enumerate() {
            let before = reading.actions[..i]
                .iter()
                .filter(|(v, _)| stem(v) == stem(verb))
                .count();
            let original = self
                .original
                .actions
                .iter()
                .filter(|(v, _)| stem(v) == stem(verb))
                .count();
            if before + 1 > original.max(1) {
                return Err(Rejection::RepeatedAction { verb: verb.clone() });
            }
        }
        let same_objects = reading.objects.len() == self.original.objects.len()
            && reading.objects.iter().zip(&self.original.objects).all(
                |((colour_a, ids_a), (colour_b, ids_b))| {
                    colour_a == colour_b && ids_a.iter().any(|id| ids_b.contains(id))
                },
            );
        if !same_objects {
            return Err(Rejection::Reordered);
        }
        // The grounded words in the original's order: "push the right blue cup" names
        // another cup and no direction, though it says every word of "push the blue cup to
        // the right".
        let same_order = reading.grounded.len() == self.original.grounded.len()
            && reading.grounded.iter().zip(&self.original.grounded).all(
                |((_, category_a, ids_a), (_, category_b, ids_b))| {
                    category_a == category_b && ids_a.iter().any(|id| ids_b.contains(id))
                },
            );
        if same_order {
            Ok(())
        } else {
            Err(Rejection::OrderChanged)
        }
    }
}

/// The language rules: words, not markup, identifiers, commentary or numbering.
fn check_language(candidate: &str, original_words: &str) -> std::result::Result<(), Rejection> {
    let raw: Vec<&str> = candidate.split_whitespace().collect();
    for word in &raw {
        let inner = word.trim_matches(|c: char| !c.is_alphanumeric());
        let camel = inner
            .chars()
            .zip(inner.chars().skip(1))
            .any(|(a, b)| a.is_lowercase() && b.is_uppercase());
        if inner.contains('_') || camel {
            return Err(Rejection::Identifier);
        }
    }
    if candidate.contains([
        '*', '`', '#', '[', ']', '{', '}', '<', '>', '|', '\\', '=', '~',
    ]) {
        return Err(Rejection::Markup);
    }
    let quoted = candidate.contains(['"', '“', '”', '«', '»'])
        || candidate.contains(" '")
        || candidate.starts_with('\'');
    if quoted && tokens(candidate).join(" ").contains(original_words) {
        return Err(Rejection::QuotesOriginal);
    }
    if candidate.contains(':') {
        return Err(Rejection::Commentary { word: ":".into() });
    }
    let alphabetic = raw
        .iter()
        .filter(|w| {
            let inner = w.trim_matches(|c: char| !c.is_alphanumeric());
            !inner.is_empty()
                && inner
                    .chars()
                    .all(|c| c.is_alphabetic() || c == '-' || c == '\'')
        })
        .count();
    if alphabetic < 2 || (alphabetic as f64) < 0.75 * raw.len() as f64 {
        return Err(Rejection::NotLanguage);
    }
    let numbering = raw.iter().any(|w| {
        let digits = w.chars().filter(char::is_ascii_digit).count();
        digits > 0 && w.chars().any(|c| c == '.' || c == ')') && digits < w.chars().count()
    });
    if numbering {
        return Err(Rejection::NotLanguage);
    }
    Ok(())
}
