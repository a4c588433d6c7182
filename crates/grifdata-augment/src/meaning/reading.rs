//! How an instruction is read into what the check compares: its grounded concepts, actions,
//! objects in order, antonym words, and the words that mark commentary or nobody knows.

use std::collections::{BTreeMap, BTreeSet};

use super::Category;
use super::vocabulary::{Meaning, Vocabulary};

/// What an instruction says, as the check sees it.
#[derive(Debug, Clone, Default)]
pub(super) struct Reading {
    /// Grounded concepts and the first form that named each.
    pub(super) concepts: BTreeMap<(Category, String), String>,
    /// Each grounded phrase with all the concepts it may mean.
    pub(super) grounded: Vec<(String, Category, Vec<String>)>,
    /// Antonym words present (concept ids and antonym words).
    pub(super) antonym_words: BTreeSet<String>,
    /// Words that mark commentary.
    pub(super) meta: Vec<String>,
    /// Words nobody knows.
    pub(super) unknown: Vec<String>,
    /// Whether the first word that is not a frame ("please", "can you") is a verb in its
    /// base form: an imperative.
    pub(super) imperative: bool,
    /// Mentions per grounded concept (a repeated "upside down upside down" counts twice).
    pub(super) mentions: BTreeMap<(Category, String), usize>,
    /// Each verb phrase, in order, with the actions it may say (a verb of no `[actions]` entry is an
    /// action of its own, `verb:<phrase>`).
    pub(super) actions: Vec<(String, Vec<String>)>,
    /// Object mentions in order, each with the colour right before it, if any.
    pub(super) objects: Vec<(Option<String>, Vec<String>)>,
    /// A word that can only be a verb right after an article ("to do the sweep the can"):
    /// the action is used as a noun, so the text is no command.
    pub(super) verb_as_noun: bool,
}

impl Reading {
    /// Reads `text` under `vocabulary`, phrase by phrase (longest match first).
    pub(super) fn of(vocabulary: &Vocabulary, text: &str) -> Self {
        let mut r = Self::default();
        let mut first_content = None;
        let mut colour_before: Option<String> = None;
        let mut after_article = false;
        for (phrase, meanings) in vocabulary.read(text) {
            let only_verb = meanings.as_ref().is_some_and(|m| {
                m.iter().all(|m| {
                    matches!(
                        m,
                        Meaning::Verb | Meaning::Action(_) | Meaning::AntonymWord(_)
                    )
                })
            });
            r.verb_as_noun |= after_article && only_verb;
            after_article = matches!(phrase.as_str(), "the" | "a" | "an");
            let frame = meanings
                .as_ref()
                .is_some_and(|m| m.iter().all(|m| *m == Meaning::Plain));
            if !frame && first_content.is_none() {
                first_content = Some(
                    meanings
                        .as_ref()
                        .is_some_and(|m| m.contains(&Meaning::Verb)),
                );
            }
            let Some(meanings) = meanings else {
                if !vocabulary.is_known(&phrase) {
                    r.unknown.push(phrase);
                }
                colour_before = None;
                continue;
            };
            if meanings.contains(&Meaning::Verb) {
                let mut ids: Vec<String> = meanings
                    .iter()
                    .filter_map(|m| match m {
                        Meaning::Action(id) => Some(id.clone()),
                        _ => None,
                    })
                    .collect();
                // An action is an antonym word only when the verb says nothing else ("slide"
                // may be a push, so it is no antonym of "pull").
                if let [id] = ids.as_slice() {
                    r.antonym_words.insert(id.clone());
                }
                if ids.is_empty() {
                    ids.push(format!("verb:{phrase}"));
                }
                r.actions.push((phrase.clone(), ids));
            }
            let object_ids: Vec<String> = meanings
                .iter()
                .filter_map(|m| match m {
                    Meaning::Grounded(Category::Object, id) => Some(id.clone()),
                    _ => None,
                })
                .collect();
            let colour = meanings.iter().find_map(|m| match m {
                Meaning::Grounded(Category::Colour, id) => Some(id.clone()),
                _ => None,
            });
            if !object_ids.is_empty() {
                r.objects.push((colour_before.take(), object_ids));
            }
            colour_before = colour;
            let mut by_category: BTreeMap<Category, Vec<String>> = BTreeMap::new();
            for m in &meanings {
                match m {
                    Meaning::Grounded(category, id) => {
                        r.concepts
                            .entry((*category, id.clone()))
                            .or_insert_with(|| phrase.clone());
                        *r.mentions.entry((*category, id.clone())).or_default() += 1;
                        r.antonym_words.insert(id.clone());
                        by_category.entry(*category).or_default().push(id.clone());
                    }
                    Meaning::AntonymWord(word) => {
                        r.antonym_words.insert(word.clone());
                    }
                    Meaning::Meta => r.meta.push(phrase.clone()),
                    Meaning::Plain | Meaning::Verb | Meaning::Action(_) => {}
                }
            }
            for (category, ids) in by_category {
                r.grounded.push((phrase.clone(), category, ids));
            }
        }
        r.imperative = first_content == Some(true);
        r
    }
}
