//! The vocabulary the meaning check knows: the TOML file format, [`Vocabulary`] (phrases and
//! their meanings, adapted to a dataset by [`Vocabulary::for_dataset`]), the embedded
//! [`DEFAULT_VOCABULARY`], [`VocabularyError`], and the word helpers (tokens, singulars,
//! stems) that reading text against it needs.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use serde::Deserialize;

use super::Category;
use crate::error::{AugmentError, Result};

/// The embedded vocabulary, `prompts/vocabulary.toml`.
pub const DEFAULT_VOCABULARY: &str = include_str!("../../../../prompts/vocabulary.toml");

/// Longest phrase, in words, that a vocabulary form may have.
const MAX_PHRASE_WORDS: usize = 6;

/// Why a vocabulary file is unusable. Its `Display` is the message `--vocabulary` shows.
#[derive(Debug, thiserror::Error)]
pub enum VocabularyError {
    /// Not TOML, or not the layout of `prompts/vocabulary.toml` (a table missing, a wrong
    /// type).
    #[error(transparent)]
    Toml(#[from] toml::de::Error),
    /// A form with no words or more than the longest phrase allowed.
    #[error("form {form:?} must have 1 to {max} words", max = MAX_PHRASE_WORDS)]
    FormLength {
        /// The form as the file spells it.
        form: String,
    },
    /// An `[antonyms]` word that no concept, action or `[antonym_forms]` entry defines.
    #[error("antonym '{word}' is neither a concept, an action nor an [antonym_forms] entry")]
    UnknownAntonym {
        /// The word.
        word: String,
    },
}

/// What a phrase of the vocabulary means.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Meaning {
    /// A form of concept `id` of `category`.
    Grounded(Category, String),
    /// A form of an antonym word that is no grounded concept (`open`, `push`).
    AntonymWord(String),
    /// A verb that says action `id` of the `[actions]` table.
    Action(String),
    /// A verb in its base form (or a multi-word verb): what an instruction starts with.
    Verb,
    /// A function word or frame: known, not grounded.
    Plain,
    /// A word that marks commentary.
    Meta,
}

#[derive(Debug, Deserialize)]
struct PhraseList {
    phrases: Vec<String>,
}

#[derive(Debug, Deserialize)]
struct WordList {
    words: Vec<String>,
}

#[derive(Debug, Deserialize)]
struct PairList {
    pairs: Vec<[String; 2]>,
}

#[derive(Debug, Deserialize)]
struct VocabularyFile {
    colours: BTreeMap<String, Vec<String>>,
    directions: BTreeMap<String, Vec<String>>,
    numbers: BTreeMap<String, Vec<String>>,
    objects: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    actions: BTreeMap<String, Vec<String>>,
    antonyms: PairList,
    #[serde(default)]
    antonym_forms: BTreeMap<String, Vec<String>>,
    #[serde(default)]
    verb_phrases: Option<PhraseList>,
    #[serde(default)]
    function_phrases: Option<PhraseList>,
    verbs: WordList,
    function_words: WordList,
    meta_words: WordList,
}

/// The words the check knows: grounded concepts and their forms, antonym pairs, verbs,
/// function words and commentary markers. See the module docs.
#[derive(Debug, Clone)]
pub struct Vocabulary {
    /// Phrase (space-joined lowercase words) -> its meanings.
    phrases: HashMap<String, Vec<Meaning>>,
    antonyms: Vec<[String; 2]>,
    /// `sha256:` of the file text, for cache keys and reports.
    hash: String,
}

/// Lowercase word tokens: letters, digits, and `-` / `'` inside a word. Other characters
/// separate words.
pub(super) fn tokens(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    for c in text.chars() {
        if c.is_alphanumeric() || ((c == '-' || c == '\'') && !word.is_empty()) {
            word.extend(c.to_lowercase());
        } else if !word.is_empty() {
            out.push(std::mem::take(&mut word));
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out.into_iter()
        .map(|w| w.trim_end_matches(['-', '\'']).to_owned())
        .filter(|w| !w.is_empty())
        .collect()
}

/// The singular of a plural noun form, when `word` looks like one.
fn singulars(word: &str) -> Vec<String> {
    let mut out = Vec::new();
    if let Some(stem) = word.strip_suffix("ies") {
        out.push(format!("{stem}y"));
    }
    if let Some(stem) = word.strip_suffix("es") {
        out.push(stem.to_owned());
    }
    if let Some(stem) = word.strip_suffix('s')
        && !stem.ends_with('s')
    {
        out.push(stem.to_owned());
    }
    out
}

/// Stems of an inflected verb or noun (`moves`, `placing`, `placed`), for the known-word test.
fn stems(word: &str) -> Vec<String> {
    let mut out = singulars(word);
    for suffix in ["ing", "ed", "d"] {
        if let Some(stem) = word.strip_suffix(suffix) {
            out.push(stem.to_owned());
            out.push(format!("{stem}e"));
        }
    }
    out
}

impl Vocabulary {
    /// The embedded default (`prompts/vocabulary.toml`).
    ///
    /// # Panics
    /// Never: the embedded file is tested to parse.
    #[must_use]
    pub fn embedded() -> Self {
        #[allow(
            clippy::expect_used,
            reason = "the embedded vocabulary is tested to parse"
        )]
        Self::parse(DEFAULT_VOCABULARY).expect("the embedded vocabulary is valid")
    }

    /// Reads a vocabulary file.
    pub fn from_file(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            AugmentError::Config(format!("cannot read vocabulary {}: {e}", path.display()))
        })?;
        Self::parse(&text)
            .map_err(|e| AugmentError::Config(format!("vocabulary {}: {e}", path.display())))
    }

    /// Parses vocabulary TOML (the layout of `prompts/vocabulary.toml`).
    pub fn parse(text: &str) -> std::result::Result<Self, VocabularyError> {
        let file: VocabularyFile = toml::from_str(text)?;
        let mut v = Self {
            phrases: HashMap::new(),
            antonyms: file.antonyms.pairs.clone(),
            hash: grifdata_format::content_hash(text.as_bytes()),
        };
        for (category, table) in [
            (Category::Colour, &file.colours),
            (Category::Direction, &file.directions),
            (Category::Number, &file.numbers),
            (Category::Object, &file.objects),
        ] {
            for (concept, forms) in table {
                for form in forms {
                    v.add(form, Meaning::Grounded(category, concept.clone()))?;
                }
            }
        }
        for (action, forms) in &file.actions {
            for form in forms {
                v.add(form, Meaning::Action(action.clone()))?;
                v.add(form, Meaning::Verb)?;
            }
        }
        for (word, forms) in &file.antonym_forms {
            for form in forms {
                v.add(form, Meaning::AntonymWord(word.clone()))?;
            }
        }
        let phrases = |list: &Option<PhraseList>| {
            list.iter()
                .flat_map(|l| l.phrases.clone())
                .collect::<Vec<_>>()
        };
        for phrase in phrases(&file.verb_phrases)
            .into_iter()
            .chain(file.verbs.words)
        {
            v.add(&phrase, Meaning::Verb)?;
        }
        for phrase in phrases(&file.function_phrases)
            .into_iter()
            .chain(file.function_words.words)
        {
            v.add(&phrase, Meaning::Plain)?;
        }
        for word in file.meta_words.words {
            v.add(&word, Meaning::Meta)?;
        }
        for pair in &v.antonyms {
            for word in pair {
                if !v.phrases.values().flatten().any(|m| match m {
                    Meaning::Grounded(_, id) | Meaning::AntonymWord(id) | Meaning::Action(id) => {
                        id == word
                    }
                    _ => false,
                }) {
                    return Err(VocabularyError::UnknownAntonym { word: word.clone() });
                }
            }
        }
        Ok(v)
    }

    fn add(&mut self, phrase: &str, meaning: Meaning) -> std::result::Result<(), VocabularyError> {
        let words = tokens(phrase);
        if words.is_empty() || words.len() > MAX_PHRASE_WORDS {
            return Err(VocabularyError::FormLength {
                form: phrase.to_owned(),
            });
        }
        let meanings = self.phrases.entry(words.join(" ")).or_default();
        if !meanings.contains(&meaning) {
            meanings.push(meaning);
        }
        Ok(())
    }

    /// The antonym pairs, as concept ids, action ids or antonym words.
    pub(super) fn antonyms(&self) -> &[[String; 2]] {
        &self.antonyms
    }

    /// `sha256:` of the vocabulary text.
    #[must_use]
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// The meanings of the phrase at `words[..len]`, trying plural objects too.
    fn lookup(&self, words: &[String]) -> Option<Vec<Meaning>> {
        let phrase = words.join(" ");
        if let Some(m) = self.phrases.get(&phrase) {
            return Some(m.clone());
        }
        let (last, head) = words.split_last()?;
        for singular in singulars(last) {
            let mut candidate: Vec<String> = head.to_vec();
            candidate.push(singular);
            if let Some(m) = self.phrases.get(&candidate.join(" ")) {
                let objects: Vec<Meaning> = m
                    .iter()
                    .filter(|m| matches!(m, Meaning::Grounded(Category::Object, _)))
                    .cloned()
                    .collect();
                if !objects.is_empty() {
                    return Some(objects);
                }
            }
        }
        None
    }

    /// Reads `text` into phrases, longest match first.
    pub(super) fn read(&self, text: &str) -> Vec<(String, Option<Vec<Meaning>>)> {
        let words = tokens(text);
        let mut out = Vec::new();
        let mut i = 0;
        while i < words.len() {
            let mut found = None;
            for len in (1..=MAX_PHRASE_WORDS.min(words.len() - i)).rev() {
                if let Some(m) = self.lookup(&words[i..i + len]) {
                    found = Some((len, m));
                    break;
                }
            }
            if let Some((len, meanings)) = found {
                out.push((words[i..i + len].join(" "), Some(meanings)));
                i += len;
            } else {
                out.push((words[i].clone(), None));
                i += 1;
            }
        }
        out
    }

    /// The vocabulary adapted to a dataset's instructions: two forms of one object concept
    /// that the instructions both use become different objects, and words of the
    /// instructions the vocabulary lacks become objects (so a candidate must keep them and
    /// may not add them).
    #[must_use]
    pub fn for_dataset<'a>(&self, instructions: impl IntoIterator<Item = &'a str>) -> Self {
        let mut used: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        let mut unknown: BTreeSet<String> = BTreeSet::new();
        for instruction in instructions {
            for (phrase, meanings) in self.read(instruction) {
                match meanings {
                    Some(meanings) => {
                        for m in meanings {
                            if let Meaning::Grounded(Category::Object, id) = m {
                                let singular = self.singular_form(&phrase);
                                used.entry(id).or_default().insert(singular);
                            }
                        }
                    }
                    None if phrase.chars().any(char::is_alphabetic)
                        && !stems(&phrase).iter().any(|s| self.is_plain(s)) =>
                    {
                        unknown.insert(phrase);
                    }
                    None => {}
                }
            }
        }
        let mut adapted = self.clone();
        for (id, forms) in &used {
            if forms.len() < 2 {
                continue;
            }
            // Both forms name different things in this dataset: each is its own object.
            for meanings in adapted.phrases.values_mut() {
                meanings
                    .retain(|m| !matches!(m, Meaning::Grounded(Category::Object, i) if i == id));
            }
            for form in forms {
                let meaning = Meaning::Grounded(Category::Object, format!("{id}:{form}"));
                adapted
                    .phrases
                    .entry(form.clone())
                    .or_default()
                    .push(meaning);
            }
        }
        for word in unknown {
            let meaning = Meaning::Grounded(Category::Object, format!("dataset:{word}"));
            adapted.phrases.entry(word).or_default().push(meaning);
        }
        adapted
    }

    /// `phrase` with a plural last word made singular when the singular is a form.
    fn singular_form(&self, phrase: &str) -> String {
        if self.phrases.contains_key(phrase) {
            return phrase.to_owned();
        }
        let words: Vec<&str> = phrase.split(' ').collect();
        if let Some((last, head)) = words.split_last() {
            for s in singulars(last) {
                let mut candidate: Vec<&str> = head.to_vec();
                candidate.push(&s);
                let joined = candidate.join(" ");
                if self.phrases.contains_key(&joined) {
                    return joined;
                }
            }
        }
        phrase.to_owned()
    }

    fn is_plain(&self, word: &str) -> bool {
        self.phrases.get(word).is_some_and(|m| {
            m.iter()
                .any(|m| matches!(m, Meaning::Plain | Meaning::Verb))
        })
    }

    pub(super) fn is_known(&self, word: &str) -> bool {
        self.phrases.contains_key(word) || stems(word).iter().any(|s| self.phrases.contains_key(s))
    }
}
