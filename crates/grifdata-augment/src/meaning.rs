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

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;

use serde::Deserialize;

use crate::error::{AugmentError, Result};

/// The embedded vocabulary, `prompts/vocabulary.toml`.
pub const DEFAULT_VOCABULARY: &str = include_str!("../../../prompts/vocabulary.toml");

/// Longest phrase, in words, that a vocabulary form may have.
const MAX_PHRASE_WORDS: usize = 6;

/// A grounded category: words a paraphrase must keep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Category {
    /// Colour words.
    Colour,
    /// Directions and spatial relations.
    Direction,
    /// Numbers, ordinals and quantifiers.
    Number,
    /// Object and fixture nouns.
    Object,
}

impl Category {
    /// Its name in messages.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Colour => "colour",
            Self::Direction => "direction",
            Self::Number => "number",
            Self::Object => "object",
        }
    }
}

/// Why a candidate was rejected. [`Rejection::name`] is the reason's stable name (for
/// counts), its `Display` the full reason, [`Rejection::hint`] what to tell the model.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Rejection {
    /// Nothing left after cleaning.
    Empty,
    /// The same words as the original (ignoring case and punctuation).
    SameAsOriginal,
    /// The same words as an item already kept.
    Duplicate,
    /// Far longer than the original.
    TooLong,
    /// Far shorter than the original.
    TooShort,
    /// Contains control characters.
    ControlCharacters,
    /// Not mostly words: numbering residue, numbers or symbols.
    NotLanguage,
    /// Markup characters (`**`, backticks, `#`, brackets).
    Markup,
    /// A `snake_case` or `camelCase` identifier.
    Identifier,
    /// Commentary about the task ("rephrased", "here are", a label with a colon).
    Commentary {
        /// The word that marks it.
        word: String,
    },
    /// The original in quotes.
    QuotesOriginal,
    /// A word the vocabulary and the dataset do not know.
    UnknownWord {
        /// The word.
        word: String,
    },
    /// The opposite of a word of the original.
    Antonym {
        /// The original's word.
        original: String,
        /// The candidate's opposite.
        candidate: String,
    },
    /// A grounded word of the original is missing.
    Missing {
        /// Its category.
        category: Category,
        /// The original's word.
        word: String,
    },
    /// A grounded word the original lacks.
    Added {
        /// Its category.
        category: Category,
        /// The candidate's word.
        word: String,
    },
    /// Not an instruction: it does not start with a verb ("the drawer is closed",
    /// "knocked over the apple", "the blue towel").
    NotAnInstruction,
    /// A grounded word said more often than in the original ("to the left of the can" for
    /// "push the can to the left", "upside down upside down").
    Repeated {
        /// Its category.
        category: Category,
        /// The word.
        word: String,
    },
    /// The same action twice ("flip it upside down and flip it over").
    RepeatedAction {
        /// The verb.
        verb: String,
    },
    /// The objects in another order or with their colours swapped: "stack the blue pot on
    /// the red pot" for "stack the red pot on the blue pot".
    Reordered,
    /// The grounded words in another order: "push the right blue cup" for "push the blue
    /// cup to the right" (a direction become a modifier).
    OrderChanged,
    /// A verb that says none of the original's actions: "take" for "knock over".
    ActionChanged {
        /// The original's verb.
        original: String,
        /// The candidate's verb.
        candidate: String,
    },
    /// An action of the original that no verb of the candidate says.
    ActionLost {
        /// The original's verb.
        verb: String,
    },
}

impl Rejection {
    /// The reason's stable name, for counts in reports.
    #[must_use]
    pub fn name(&self) -> String {
        match self {
            Self::Empty => "empty".into(),
            Self::SameAsOriginal => "same as the original".into(),
            Self::Duplicate => "duplicate".into(),
            Self::TooLong => "too long".into(),
            Self::TooShort => "too short".into(),
            Self::ControlCharacters => "control characters".into(),
            Self::NotLanguage => "not language".into(),
            Self::Markup => "markup".into(),
            Self::Identifier => "identifier".into(),
            Self::Commentary { .. } => "commentary".into(),
            Self::QuotesOriginal => "quotes the original".into(),
            Self::UnknownWord { .. } => "unknown content word".into(),
            Self::Antonym { .. } => "antonym".into(),
            Self::Missing { category, .. } => format!("{} lost", category.name()),
            Self::Added { category, .. } => format!("{} added", category.name()),
            Self::NotAnInstruction => "not an instruction".into(),
            Self::Repeated { category, .. } => format!("{} repeated", category.name()),
            Self::RepeatedAction { .. } => "action repeated".into(),
            Self::Reordered => "objects reordered".into(),
            Self::OrderChanged => "word order changed".into(),
            Self::ActionChanged { .. } => "action changed".into(),
            Self::ActionLost { .. } => "action lost".into(),
        }
    }

    /// What to tell the model when asking again.
    #[must_use]
    pub fn hint(&self) -> String {
        match self {
            Self::Empty | Self::NotLanguage => {
                "write each instruction in words; do not number the items".into()
            }
            Self::SameAsOriginal => "change the wording, not only case or punctuation".into(),
            Self::Duplicate => "make every instruction different from the others".into(),
            Self::TooLong | Self::TooShort => {
                "keep each instruction about as long as the original".into()
            }
            Self::ControlCharacters | Self::Markup => {
                "plain text only, no markup such as ** or #".into()
            }
            Self::Identifier => "write sentences, not identifiers like take_plate".into(),
            Self::Commentary { .. } => "give only the instructions, with no commentary".into(),
            Self::QuotesOriginal => "do not quote or repeat the original".into(),
            Self::UnknownWord { word } => {
                format!("use only words about the original's objects and places (not '{word}')")
            }
            Self::Antonym {
                original,
                candidate,
            } => format!("keep '{original}'; never say '{candidate}'"),
            Self::Missing { category, word } => format!("keep the {} '{word}'", category.name()),
            Self::Added { category, word } => {
                format!("do not add the {} '{word}'", category.name())
            }
            Self::NotAnInstruction => "start each one with a verb, as a command".into(),
            Self::Repeated { word, .. } => format!("say '{word}' only once"),
            Self::RepeatedAction { verb } => format!("do not repeat the action '{verb}'"),
            Self::Reordered => "keep which object goes where, and each object's colour".into(),
            Self::OrderChanged => {
                "keep the objects, colours and places in the original's order".into()
            }
            Self::ActionChanged {
                original,
                candidate,
            } => format!("keep the action '{original}'; do not say '{candidate}'"),
            Self::ActionLost { verb } => format!("keep the action '{verb}'"),
        }
    }
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Commentary { word } => write!(f, "commentary ('{word}')"),
            Self::UnknownWord { word } => write!(f, "unknown content word '{word}'"),
            Self::Antonym {
                original,
                candidate,
            } => write!(f, "antonym: '{candidate}' for '{original}'"),
            Self::Missing { category, word } => {
                write!(f, "{} lost: '{word}'", category.name())
            }
            Self::Added { category, word } => write!(f, "{} added: '{word}'", category.name()),
            Self::Repeated { category, word } => {
                write!(f, "{} repeated: '{word}'", category.name())
            }
            Self::RepeatedAction { verb } => write!(f, "action repeated: '{verb}'"),
            Self::ActionChanged {
                original,
                candidate,
            } => write!(f, "action changed: '{candidate}' for '{original}'"),
            Self::ActionLost { verb } => write!(f, "action lost: '{verb}'"),
            other => f.write_str(&other.name()),
        }
    }
}

/// What a phrase of the vocabulary means.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Meaning {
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
fn tokens(text: &str) -> Vec<String> {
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
    pub fn parse(text: &str) -> std::result::Result<Self, String> {
        let file: VocabularyFile = toml::from_str(text).map_err(|e| e.to_string())?;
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
                    return Err(format!(
                        "antonym '{word}' is neither a concept, an action nor an [antonym_forms] entry"
                    ));
                }
            }
        }
        Ok(v)
    }

    fn add(&mut self, phrase: &str, meaning: Meaning) -> std::result::Result<(), String> {
        let words = tokens(phrase);
        if words.is_empty() || words.len() > MAX_PHRASE_WORDS {
            return Err(format!(
                "form {phrase:?} must have 1 to {MAX_PHRASE_WORDS} words"
            ));
        }
        let meanings = self.phrases.entry(words.join(" ")).or_default();
        if !meanings.contains(&meaning) {
            meanings.push(meaning);
        }
        Ok(())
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
    fn read(&self, text: &str) -> Vec<(String, Option<Vec<Meaning>>)> {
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

    fn is_known(&self, word: &str) -> bool {
        self.phrases.contains_key(word) || stems(word).iter().any(|s| self.phrases.contains_key(s))
    }
}

/// What an instruction says, as the check sees it.
#[derive(Debug, Clone, Default)]
struct Reading {
    /// Grounded concepts and the first form that named each.
    concepts: BTreeMap<(Category, String), String>,
    /// Each grounded phrase with all the concepts it may mean.
    grounded: Vec<(String, Category, Vec<String>)>,
    /// Antonym words present (concept ids and antonym words).
    antonym_words: BTreeSet<String>,
    /// Words that mark commentary.
    meta: Vec<String>,
    /// Words nobody knows.
    unknown: Vec<String>,
    /// Whether the first word that is not a frame ("please", "can you") is a verb in its
    /// base form: an imperative.
    imperative: bool,
    /// Mentions per grounded concept (a repeated "upside down upside down" counts twice).
    mentions: BTreeMap<(Category, String), usize>,
    /// Each verb phrase, in order, with the actions it may say (a verb of no `[actions]` entry is an
    /// action of its own, `verb:<phrase>`).
    actions: Vec<(String, Vec<String>)>,
    /// Object mentions in order, each with the colour right before it, if any.
    objects: Vec<(Option<String>, Vec<String>)>,
    /// A word that can only be a verb right after an article ("to do the sweep the can"):
    /// the action is used as a noun, so the text is no command.
    verb_as_noun: bool,
}

impl Reading {
    fn of(vocabulary: &Vocabulary, text: &str) -> Self {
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
        for [a, b] in &self.vocabulary.antonyms {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The synthetic world's instruction vocabulary (cup and mug are different kinds there).
    fn sim_vocabulary() -> Vocabulary {
        Vocabulary::embedded().for_dataset([
            "put the red cup in the sink",
            "move the blue plate next to the blue cup",
            "stack the white mug on the purple block",
            "push the green apple to the right",
            "take the yellow bowl out of the drawer",
            "turn on the left burner",
            "flip the pot upside down",
            "sweep the sponge to the front of the table",
            "put the corn on the cutting board",
            "move the towel next to the cloth",
            "move the ladle next to the white bowl",
            "move the white bottle next to the green cup",
            "stack the mug on the purple block",
            "take the plate off the shelf",
            "push the green bowl to the left",
        ])
    }

    /// BridgeData-style instructions (no cup/mug clash).
    fn bridge_vocabulary() -> Vocabulary {
        Vocabulary::embedded().for_dataset([
            "put the spoon in the pot",
            "open the microwave",
            "move the cloth to the left of the stove",
            "take the plate off the shelf",
            "put the mug on the plate",
            "put corn in pot which is in sink",
            "close the drawer",
            "flip the mug upright",
            "push the green bowl to the left",
            "move the ladle next to the white bowl",
            "push the green apple to the right",
        ])
    }

    /// (vocabulary, original, candidate, accepted): at least 60 rows, half each way, from
    /// the synthetic world's and BridgeData's instruction patterns and the replies of a
    /// real small model.
    #[allow(clippy::too_many_lines, reason = "one table")]
    fn table() -> Vec<(bool, &'static str, &'static str, Option<&'static str>)> {
        // (sim vocabulary?, original, candidate, None = accepted / Some(reason name))
        vec![
            // Accepted: synthetic world.
            (
                true,
                "put the red cup in the sink",
                "place the red cup into the sink",
                None,
            ),
            (
                true,
                "put the red cup in the sink",
                "please set the red cup inside the basin",
                None,
            ),
            (
                true,
                "put the red cup in the sink",
                "can you drop the red cup in the sink",
                None,
            ),
            (
                true,
                "move the blue plate next to the blue cup",
                "shift the blue dish beside the blue cup",
                None,
            ),
            (
                true,
                "move the blue plate next to the blue cup",
                "slide the blue plate alongside the blue cup",
                None,
            ),
            (
                true,
                "stack the white mug on the purple block",
                "pile the white mug onto the purple cube",
                None,
            ),
            (
                true,
                "stack the white mug on the purple block",
                "set the white mug on top of the purple block",
                None,
            ),
            (
                true,
                "push the green apple to the right",
                "nudge the green apple to the right",
                None,
            ),
            (
                true,
                "push the green apple to the right",
                "shove the green apple over to the right",
                None,
            ),
            (
                true,
                "take the yellow bowl out of the drawer",
                "remove the yellow bowl from inside the drawer",
                None,
            ),
            (
                true,
                "take the yellow bowl out of the drawer",
                "get the yellow bowl out of the drawer",
                None,
            ),
            (
                true,
                "turn on the left burner",
                "switch on the left-hand burner",
                None,
            ),
            (
                true,
                "flip the pot upside down",
                "turn the pot upside-down",
                None,
            ),
            (
                true,
                "sweep the sponge to the front of the table",
                "brush the sponge to the front of the counter",
                None,
            ),
            (
                true,
                "put the corn on the cutting board",
                "place the corn onto the chopping board",
                None,
            ),
            (
                true,
                "move the towel next to the cloth",
                "bring the towel beside the cloth",
                None,
            ),
            // Accepted: BridgeData.
            (
                false,
                "put the spoon in the pot",
                "place the spoon into the saucepan",
                None,
            ),
            (
                false,
                "put the spoon in the pot",
                "drop the spoon inside the pot",
                None,
            ),
            (false, "open the microwave", "pull open the microwave", None),
            (
                false,
                "open the microwave",
                "open the microwave, please",
                None,
            ),
            (
                false,
                "move the cloth to the left of the stove",
                "shift the cloth to the left side of the stove",
                None,
            ),
            (
                false,
                "move the cloth to the left of the stove",
                "slide the cloth left of the cooktop",
                None,
            ),
            (
                false,
                "take the plate off the shelf",
                "remove the dish off the shelf",
                None,
            ),
            (
                false,
                "take the plate off the shelf",
                "get the plate off of the ledge",
                None,
            ),
            (
                false,
                "put the mug on the plate",
                "set the mug onto the plate",
                None,
            ),
            (false, "close the drawer", "shut the drawer", None),
            (false, "close the drawer", "push the drawer closed", None),
            (false, "flip the mug upright", "turn the mug upright", None),
            (
                false,
                "push the green bowl to the left",
                "shove the green bowl to the left",
                None,
            ),
            (
                false,
                "move the ladle next to the white bowl",
                "place the ladle beside the white bowl",
                None,
            ),
            (
                false,
                "put corn in pot which is in sink",
                "place the corn into the pot that is inside the sink",
                None,
            ),
            (
                false,
                "push the green apple to the right",
                "push the green apple over to the right",
                None,
            ),
            (
                true,
                "knock over the orange can",
                "tip over the orange can",
                None,
            ),
            (
                true,
                "fold the green towel",
                "fold up the green towel",
                None,
            ),
            (
                true,
                "unfold the green towel",
                "spread out the green towel",
                None,
            ),
            (
                false,
                "open the microwave",
                "swing open the microwave",
                None,
            ),
            (
                false,
                "take the plate off the shelf",
                "lift the plate off the shelf",
                None,
            ),
            (
                false,
                "put the spoon in the pot",
                "go ahead and put the spoon into the pot",
                None,
            ),
            (
                true,
                "take the plate out of the dish rack",
                "remove the dish out of the rack",
                None,
            ),
            (
                true,
                "turn on the left burner",
                "please turn on the left burner now",
                None,
            ),
            (
                true,
                "push the yellow mug to the right",
                "push the yellow mug over to the right",
                None,
            ),
            (
                true,
                "stack the blue plate on the blue block",
                "pile the blue plate on the blue cube",
                None,
            ),
            (
                false,
                "put the mug on the plate",
                "could you set the mug onto the plate",
                None,
            ),
            (false, "open the microwave", "now open the microwave", None),
            (
                true,
                "put the black mug in the drawer",
                "put the black mug into the drawer",
                None,
            ),
            (
                true,
                "knock over the blue cup",
                "tip over the blue cup",
                None,
            ),
            (
                true,
                "put the white bowl in the dish rack",
                "place the white bowl into the dish rack",
                None,
            ),
            (true, "fold the blue towel", "fold up the blue towel", None),
            // Rejected: the real small model's replies.
            (
                true,
                "push the green apple to the right",
                "push the green apple to the left",
                Some("antonym"),
            ),
            (
                true,
                "stack the mug on the purple block",
                "stack the mug on the blue block",
                Some("colour lost"),
            ),
            (
                true,
                "move the white bottle next to the green cup",
                "Moves the blue bottle to the red cup",
                Some("colour lost"),
            ),
            (
                true,
                "move the ladle next to the white bowl",
                "Move the ladle to the top",
                Some("colour lost"),
            ),
            (
                true,
                "push the green bowl to the left",
                "1.2. 2.3",
                Some("not language"),
            ),
            (
                true,
                "take the plate off the shelf",
                "take_plate_off_shelf",
                Some("identifier"),
            ),
            (
                true,
                "take the plate off the shelf",
                "**Take the plate off the shelf**: Take the plate off the shelf",
                Some("markup"),
            ),
            (
                true,
                "stack the mug on the purple block",
                "The command \"stack the mug on the purple block\" can be rephrased as",
                Some("quotes the original"),
            ),
            (
                true,
                "move the ladle next to the white bowl",
                "The answer is: 1",
                Some("commentary"),
            ),
            // Rejected: SmolLM2-135M's replies that passed the first rules, read by a person.
            (
                true,
                "stack the red pot on the blue pot",
                "stack the blue pot on the red pot",
                Some("objects reordered"),
            ),
            (
                true,
                "put the red can in the tray",
                "put the tray in the red can",
                Some("objects reordered"),
            ),
            (
                true,
                "knock over the green apple",
                "knock over the green apple to the green apple",
                Some("colour repeated"),
            ),
            (
                true,
                "put the banana in the tray",
                "put the banana in the banana tray",
                Some("object repeated"),
            ),
            (
                true,
                "flip the lemon upside down",
                "flip the lemon upside down upside down",
                Some("direction repeated"),
            ),
            (
                true,
                "close the drawer",
                "The drawer is closed",
                Some("not an instruction"),
            ),
            (
                true,
                "fold the blue towel",
                "The Blue Towel",
                Some("not an instruction"),
            ),
            (
                true,
                "knock over the green apple",
                "Knocked over the green apple",
                Some("not an instruction"),
            ),
            (
                true,
                "unfold the white towel",
                "Unfolded white towel",
                Some("not an instruction"),
            ),
            (
                true,
                "flip the blue bottle upside down",
                "Flip the blue bottle upside down and flip it over",
                Some("action repeated"),
            ),
            // Rejected: the offline lexicon's old noun swap and other flips.
            (
                true,
                "move the blue plate next to the blue cup",
                "shift the blue dish next to the blue mug",
                Some("object lost"),
            ),
            (
                true,
                "put the red cup in the sink",
                "put the red mug in the sink",
                Some("object lost"),
            ),
            (
                true,
                "move the towel next to the cloth",
                "move the cloth next to the cloth",
                Some("object lost"),
            ),
            (
                true,
                "turn on the left burner",
                "turn off the left burner",
                Some("antonym"),
            ),
            (
                true,
                "turn on the left burner",
                "turn on the right burner",
                Some("antonym"),
            ),
            (
                true,
                "flip the pot upside down",
                "turn the pot right side up",
                Some("antonym"),
            ),
            (
                true,
                "take the yellow bowl out of the drawer",
                "put the yellow bowl in the drawer",
                Some("antonym"),
            ),
            (
                true,
                "sweep the sponge to the front of the table",
                "sweep the sponge to the back of the table",
                Some("antonym"),
            ),
            (
                true,
                "put the red cup in the sink",
                "put the red cup on the sink",
                Some("direction lost"),
            ),
            (
                true,
                "put the red cup in the sink",
                "put the cup in the sink",
                Some("colour lost"),
            ),
            (
                true,
                "put the red cup in the sink",
                "put the red cup in the green sink",
                Some("colour added"),
            ),
            (
                true,
                "stack the white mug on the purple block",
                "stack the white mug on the block",
                Some("colour lost"),
            ),
            (
                true,
                "put the corn on the cutting board",
                "put the corn on the tray",
                Some("object lost"),
            ),
            (
                true,
                "push the green apple to the right",
                "push the green apple and the banana to the right",
                Some("object added"),
            ),
            (
                false,
                "open the microwave",
                "close the microwave",
                Some("antonym"),
            ),
            (
                false,
                "close the drawer",
                "open the drawer",
                Some("antonym"),
            ),
            (
                false,
                "put the spoon in the pot",
                "put the spoon in the pan",
                Some("object lost"),
            ),
            (
                false,
                "put the spoon in the pot",
                "put the two spoons in the pot",
                Some("number added"),
            ),
            (
                false,
                "put the spoon in the pot",
                "put the spoon in the pot, as the instruction says",
                Some("commentary"),
            ),
            (
                false,
                "put the spoon in the pot",
                "Here are the variations",
                Some("commentary"),
            ),
            (
                false,
                "put the spoon in the pot",
                "putSpoonInPot",
                Some("identifier"),
            ),
            (
                false,
                "put the spoon in the pot",
                "`put the spoon in the pot`",
                Some("markup"),
            ),
            (
                false,
                "put the spoon in the pot",
                "# put the spoon in the pot",
                Some("markup"),
            ),
            (
                false,
                "put the spoon in the pot",
                "3) 4) 5)",
                Some("not language"),
            ),
            (
                false,
                "put the spoon in the pot",
                "put the spoon in the pot, said the robot",
                Some("unknown content word"),
            ),
            (
                false,
                "move the cloth to the left of the stove",
                "move the cloth to the right of the stove",
                Some("antonym"),
            ),
            (
                false,
                "move the cloth to the left of the stove",
                "move the cloth near the stove",
                Some("direction lost"),
            ),
            (
                false,
                "take the plate off the shelf",
                "put the plate on the shelf",
                Some("antonym"),
            ),
            (
                false,
                "flip the mug upright",
                "flip the mug upside down",
                Some("antonym"),
            ),
            // The action: a real small model's replies, and the verbs of one action.
            (
                true,
                "knock over the green bottle",
                "tip over the green bottle",
                None,
            ),
            (
                false,
                "knock over the white can",
                "Knock the white can",
                Some("action changed"),
            ),
            (
                true,
                "knock over the white can",
                "You can knock over the white can",
                None,
            ),
            // A real small model's reply: the action used as a noun.
            (
                false,
                "sweep the can to the front of the table",
                "To do the sweep the can to the front of the table",
                Some("not an instruction"),
            ),
            (
                true,
                "sweep the can to the front of the table",
                "To sweep the can to the front of the table",
                None,
            ),
            // A real small model's reply: every word kept, the direction become a modifier.
            (
                true,
                "push the blue cup to the right",
                "push blue cup to the right",
                None,
            ),
            (
                true,
                "push the blue cup to the right",
                "push the right blue cup",
                Some("word order changed"),
            ),
            (
                true,
                "push the green apple to the left",
                "push green apple to the left",
                None,
            ),
            (
                true,
                "push the green apple to the left",
                "push to the left of the green apple",
                Some("word order changed"),
            ),
            (
                true,
                "turn on the left burner",
                "switch on the left burner",
                None,
            ),
            (
                false,
                "put the spoon in the pot",
                "drop the spoon into the pot",
                None,
            ),
            (
                true,
                "knock over the blue cup",
                "take the blue cup",
                Some("action changed"),
            ),
            (
                true,
                "sweep the sponge to the front of the table",
                "wash the sponge to the front of the table",
                Some("action changed"),
            ),
            (
                true,
                "fold the blue towel",
                "hold the blue towel",
                Some("action changed"),
            ),
        ]
    }

    #[test]
    fn the_table_of_real_instruction_patterns() {
        let (sim, bridge) = (sim_vocabulary(), bridge_vocabulary());
        let rows = table();
        let accepted = rows.iter().filter(|r| r.3.is_none()).count();
        assert!(rows.len() >= 60, "{} rows", rows.len());
        assert_eq!(accepted * 2, rows.len(), "half accepted, half rejected");
        let mut wrong = Vec::new();
        for (is_sim, original, candidate, expected) in rows {
            let vocabulary = if is_sim { &sim } else { &bridge };
            let got = MeaningCheck::new(original, vocabulary)
                .check(candidate)
                .err()
                .map(|r| r.name());
            if got.as_deref() != expected {
                wrong.push(format!(
                    "{original:?} -> {candidate:?}: expected {expected:?}, got {got:?}"
                ));
            }
        }
        assert!(wrong.is_empty(), "\n{}", wrong.join("\n"));
    }

    #[test]
    fn the_dataset_decides_which_nouns_are_synonyms() {
        // Block and cube are synonyms, unless the dataset uses both (for different things).
        let original = "stack the red block on the blue block";
        let candidate = "pile the red cube on the blue block";
        let one = Vocabulary::embedded().for_dataset([original, "put the block in the tray"]);
        assert_eq!(MeaningCheck::new(original, &one).check(candidate), Ok(()));
        let both = Vocabulary::embedded().for_dataset([original, "put the cube in the tray"]);
        assert_eq!(
            MeaningCheck::new(original, &both).check(candidate),
            Err(Rejection::Added {
                category: Category::Object,
                word: "cube".into()
            })
        );
        // Cup and mug, towel and cloth: different kinds in the synthetic world, never
        // synonyms by default.
        let embedded = Vocabulary::embedded();
        let sim = MeaningCheck::new("move the blue plate next to the blue cup", &embedded);
        assert_eq!(
            sim.check("move the blue plate next to the blue mug"),
            Err(Rejection::Missing {
                category: Category::Object,
                word: "cup".into()
            })
        );
    }

    #[test]
    fn reasons_become_hints_for_the_model() {
        let bridge = bridge_vocabulary();
        let check = MeaningCheck::new("push the green bowl to the left", &bridge);
        let r = check.check("push the bowl to the left").unwrap_err();
        assert_eq!(r.hint(), "keep the colour 'green'");
        let r = check.check("push the green bowl to the right").unwrap_err();
        assert_eq!(r.hint(), "keep 'left'; never say 'right'");
        assert_eq!(
            check.check("1. 2. 3.").unwrap_err().hint(),
            "write each instruction in words; do not number the items"
        );
    }

    #[test]
    fn a_vocabulary_file_is_checked_when_read() {
        assert!(Vocabulary::parse(DEFAULT_VOCABULARY).is_ok());
        let broken = DEFAULT_VOCABULARY.replace("[\"push\", \"pull\"]", "[\"push\", \"yeet\"]");
        let error = Vocabulary::parse(&broken).unwrap_err();
        assert!(error.contains("yeet"), "{error}");
        assert!(Vocabulary::parse("colours = 3").is_err());
    }
}
