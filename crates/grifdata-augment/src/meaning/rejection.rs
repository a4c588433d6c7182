//! Why a candidate paraphrase was rejected: the grounded [`Category`] a word belongs to and
//! the [`Rejection`] reasons, with their stable names, messages and hints for the model.

use std::fmt;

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
