//! Reading paraphrases out of model replies, and deciding which ones to keep.
//!
//! Replies are untrusted text: they are cut to [`MAX_REPLY_CHARS`], and every kept item is a
//! single line without control characters, within length bounds, different from the
//! original and from the other items.

/// Longest reply considered; anything after is ignored.
pub const MAX_REPLY_CHARS: usize = 8_000;
/// Longest paraphrase kept, whatever the original's length.
pub const MAX_ITEM_CHARS: usize = 200;

pub use crate::meaning::Rejection;
use crate::meaning::{MeaningCheck, Vocabulary};

fn strip_marker(line: &str) -> Option<&str> {
    let trimmed = line.trim_start();
    for bullet in ["- ", "* ", "• ", "– "] {
        if let Some(rest) = trimmed.strip_prefix(bullet) {
            return Some(rest);
        }
    }
    let inner = trimmed.strip_prefix('(').unwrap_or(trimmed);
    let digits = inner.bytes().take_while(u8::is_ascii_digit).count();
    if digits == 0 || digits > 3 {
        return None;
    }
    let rest = &inner[digits..];
    for separator in [". ", ") ", ": ", " - ", " – ", ".", ")"] {
        if let Some(after) = rest.strip_prefix(separator) {
            return Some(after);
        }
    }
    None
}

/// Removes list noise around an item: quotes, trailing periods, extra spaces.
fn clean(item: &str) -> String {
    let mut text = item.trim();
    loop {
        let before = text;
        for (open, close) in [
            ("\"", "\""),
            ("'", "'"),
            ("“", "”"),
            ("‘", "’"),
            ("`", "`"),
            ("**", "**"),
        ] {
            if text.len() > open.len() + close.len()
                && text.starts_with(open)
                && text.ends_with(close)
            {
                text = text[open.len()..text.len() - close.len()].trim();
            }
        }
        text = text.trim_end_matches(['.', '!']).trim();
        if text == before {
            break;
        }
    }
    text.split(' ')
        .filter(|w| !w.is_empty())
        .collect::<Vec<_>>()
        .join(" ")
}

/// The candidate items of a reply, in order. Numbered or bulleted lines are items and other
/// lines are prose; a reply without any marker is read as one item per line.
#[must_use]
pub fn parse_items(reply: &str) -> Vec<String> {
    let reply: String = reply.chars().take(MAX_REPLY_CHARS).collect();
    let lines: Vec<&str> = reply
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let marked: Vec<String> = lines
        .iter()
        .filter_map(|l| strip_marker(l))
        .map(clean)
        .collect();
    if !marked.is_empty() {
        return marked;
    }
    lines
        .iter()
        .filter(|l| !l.ends_with(':'))
        .map(|l| clean(l))
        .collect()
}

/// The items of a reply under constrained decoding (`{"paraphrases": [...]}`); a reply that
/// is not that JSON (a server that ignored the schema) is read as a list.
#[must_use]
pub fn parse_json_items(reply: &str) -> Vec<String> {
    let reply: String = reply.chars().take(MAX_REPLY_CHARS).collect();
    match serde_json::from_str::<serde_json::Value>(&reply) {
        Ok(value) => value["paraphrases"]
            .as_array()
            .map(|items| {
                items
                    .iter()
                    .filter_map(serde_json::Value::as_str)
                    .map(clean)
                    .collect()
            })
            .unwrap_or_default(),
        // Cut off by the token limit mid-array: the strings that did close are items.
        Err(_) if reply.trim_start().starts_with('{') => closed_json_strings(&reply),
        Err(_) => parse_items(&reply),
    }
}

/// The complete JSON string literals inside the first `[` of truncated JSON, unescaped.
fn closed_json_strings(text: &str) -> Vec<String> {
    let Some(start) = text.find('[') else {
        return Vec::new();
    };
    let bytes = text.as_bytes();
    let mut items = Vec::new();
    let mut i = start + 1;
    while i < bytes.len() {
        match bytes[i] {
            b'"' => {
                let mut j = i + 1;
                while j < bytes.len() && bytes[j] != b'"' {
                    j += if bytes[j] == b'\\' { 2 } else { 1 };
                }
                if j >= bytes.len() {
                    break;
                }
                if let Ok(item) = serde_json::from_str::<String>(&text[i..=j]) {
                    items.push(clean(&item));
                }
                i = j + 1;
            }
            b']' => break,
            _ => i += 1,
        }
    }
    items
}

/// Lowercase words without punctuation, for comparisons.
#[must_use]
pub fn normalized(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                ' '
            }
        })
        .collect::<String>()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

/// Decides which items to keep for one instruction: the form rules here, then the meaning
/// check ([`MeaningCheck`]).
#[derive(Debug, Clone)]
pub struct Validator<'a> {
    original: String,
    min_chars: usize,
    max_chars: usize,
    meaning: MeaningCheck<'a>,
}

impl<'a> Validator<'a> {
    /// Bounds derived from the original: at least a quarter of its length (3 characters
    /// minimum), at most three times its length plus 40, never above [`MAX_ITEM_CHARS`];
    /// meaning checked under `vocabulary` (adapted to the dataset).
    #[must_use]
    pub fn new(original: &str, vocabulary: &'a Vocabulary) -> Self {
        let length = original.chars().count();
        Self {
            original: normalized(original),
            min_chars: (length / 4).max(3),
            max_chars: (length * 3 + 40).min(MAX_ITEM_CHARS),
            meaning: MeaningCheck::new(original, vocabulary),
        }
    }

    /// Checks one item against the original and the items already `kept`.
    pub fn check(&self, item: &str, kept: &[String]) -> Result<(), Rejection> {
        if item.chars().any(char::is_control) {
            return Err(Rejection::ControlCharacters);
        }
        let words = normalized(item);
        if words.is_empty() {
            return Err(Rejection::Empty);
        }
        let length = item.chars().count();
        if length > self.max_chars {
            return Err(Rejection::TooLong);
        }
        if length < self.min_chars {
            return Err(Rejection::TooShort);
        }
        // Form first: `take_plate_off_shelf` is an identifier, not the original.
        self.meaning.check_form(item)?;
        if words == self.original {
            return Err(Rejection::SameAsOriginal);
        }
        if kept.iter().any(|k| normalized(k) == words) {
            return Err(Rejection::Duplicate);
        }
        self.meaning.check_meaning(item)
    }

    /// Adds the acceptable `items` to `kept` until it holds `n`; returns the rejections.
    pub fn extend(
        &self,
        kept: &mut Vec<String>,
        items: Vec<String>,
        n: usize,
    ) -> Vec<(String, Rejection)> {
        let mut rejected = Vec::new();
        for item in items {
            if kept.len() >= n {
                break;
            }
            match self.check(&item, kept) {
                Ok(()) => kept.push(item),
                Err(reason) => rejected.push((sanitize_for_report(&item), reason)),
            }
        }
        rejected
    }
}

/// A safe, short rendering of untrusted text for reports and logs.
#[must_use]
pub fn sanitize_for_report(text: &str) -> String {
    let cleaned: String = text
        .chars()
        .map(|c| if c.is_control() { ' ' } else { c })
        .take(80)
        .collect();
    cleaned.trim().to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_list_formats_models_produce() {
        let reply = "Sure! Here are 5 variations:\n\n1. Place the red cup into the sink.\n2) Put the red mug in the basin\n3 - \"Set the red cup inside the sink.\"\n- Drop the red cup in the sink!\n10. Move the red cup to the sink\n\nLet me know if you need more.";
        assert_eq!(
            parse_items(reply),
            vec![
                "Place the red cup into the sink",
                "Put the red mug in the basin",
                "Set the red cup inside the sink",
                "Drop the red cup in the sink",
                "Move the red cup to the sink",
            ]
        );
        assert_eq!(parse_items("open it\nshut it"), vec!["open it", "shut it"]);
        assert_eq!(
            parse_items("(1) **Open the drawer**"),
            vec!["Open the drawer"]
        );
    }

    #[test]
    fn rejects_bad_items_with_reasons() {
        let vocabulary = Vocabulary::embedded();
        let v = Validator::new("put the red cup in the sink", &vocabulary);
        let mut kept = Vec::new();
        let rejected = v.extend(
            &mut kept,
            vec![
                "Put the red cup in the sink!".into(),
                "place the red cup into the sink".into(),
                "Place the red cup into the sink".into(),
                String::new(),
                "ok".into(),
                "x".repeat(300),
                "put the cup\u{7} in the sink".into(),
                "set the red cup inside the basin".into(),
            ],
            5,
        );
        assert_eq!(
            kept,
            vec![
                "place the red cup into the sink",
                "set the red cup inside the basin"
            ]
        );
        let reasons: Vec<Rejection> = rejected.into_iter().map(|r| r.1).collect();
        assert_eq!(
            reasons,
            vec![
                Rejection::SameAsOriginal,
                Rejection::Duplicate,
                Rejection::Empty,
                Rejection::TooShort,
                Rejection::TooLong,
                Rejection::ControlCharacters,
            ]
        );
    }

    #[test]
    fn reads_structured_replies_even_when_cut_off() {
        assert_eq!(
            parse_json_items(r#"{"paraphrases": ["open the drawer, please", "pull \"it\" open"]}"#),
            ["open the drawer, please", "pull \"it\" open"]
        );
        assert_eq!(
            parse_json_items(r#"{"paraphrases": ["swing open the drawer", "pull open the dr"#),
            ["swing open the drawer"]
        );
        assert_eq!(
            parse_json_items("1. open it\n2. shut it"),
            ["open it", "shut it"]
        );
    }

    #[test]
    fn stops_at_n() {
        let vocabulary = Vocabulary::embedded();
        let v = Validator::new("open the drawer", &vocabulary);
        let mut kept = Vec::new();
        v.extend(
            &mut kept,
            [
                "pull open the drawer",
                "swing open the drawer",
                "open the drawer, please",
                "please open the drawer",
                "can you open the drawer",
                "now open the drawer",
                "try to open the drawer",
            ]
            .map(String::from)
            .to_vec(),
            5,
        );
        assert_eq!(kept.len(), 5);
    }
}
