//! The text tokenizer: a `tokenizers` `WordPiece` tokenizer (BERT normalizer: lowercase,
//! accents stripped; BERT pre-tokenizer: whitespace and punctuation) whose vocabulary is built
//! from the dataset's instructions and paraphrases: `[PAD]` (id 0), `[UNK]` (1), every
//! character alone and as a `##` continuation (so an unseen word decomposes into characters
//! instead of `[UNK]`), then whole words by frequency, ties by spelling. The crate's own
//! trainer assigns ids to equally frequent tokens in hash order, which made two runs with the
//! same seed differ; this construction is deterministic.
//!
//! Beside it, what the trainers do with text: a run's tokenizer from its training tasks
//! (`dataset_tokenizer`), the text a sample shows (`pick_text`: the instruction or one of
//! its paraphrases), and a batch's token rows cut to its longest (`trim_tokens`).

use std::collections::{HashMap, HashSet};
use std::path::Path;

use grifdata_format::rng::Rng;

use tokenizers::models::wordpiece::WordPiece;
use tokenizers::normalizers::bert::BertNormalizer;
use tokenizers::pre_tokenizers::bert::BertPreTokenizer;
use tokenizers::{AddedToken, Tokenizer};

use crate::error::{Result, TrainError};

/// A trained tokenizer with a fixed sequence length.
pub struct TextTokenizer {
    inner: Tokenizer,
    /// Tokens per sequence.
    pub max_len: usize,
    /// An end-of-text id that a cut sequence must still end with (CLIP pools there).
    eos: Option<u32>,
}

fn err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Tokenizer(e.to_string())
}

impl TextTokenizer {
    /// Builds the vocabulary from `corpus` with at most `vocab` tokens.
    pub fn train(corpus: &[String], vocab: usize, max_len: usize) -> Result<Self> {
        let mut counts: std::collections::BTreeMap<String, u64> = std::collections::BTreeMap::new();
        let mut chars: std::collections::BTreeSet<char> = std::collections::BTreeSet::new();
        for text in corpus {
            for word in words(text) {
                chars.extend(word.chars());
                *counts.entry(word).or_default() += 1;
            }
        }
        let mut ids: Vec<String> = vec!["[PAD]".into(), "[UNK]".into()];
        ids.extend(chars.iter().map(char::to_string));
        ids.extend(chars.iter().map(|c| format!("##{c}")));
        let mut by_count: Vec<(String, u64)> = counts
            .into_iter()
            .filter(|(w, _)| w.chars().count() > 1)
            .collect();
        by_count.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        for (w, _) in by_count {
            if ids.len() >= vocab.max(ids.len()) {
                break;
            }
            ids.push(w);
        }
        let map: ahash::AHashMap<String, u32> = ids
            .iter()
            .enumerate()
            .map(|(i, t)| (t.clone(), i as u32))
            .collect();
        let model = WordPiece::builder()
            .vocab(map)
            .unk_token("[UNK]".into())
            .continuing_subword_prefix("##".into())
            .build()
            .map_err(err)?;
        let mut inner = Tokenizer::new(model);
        inner
            .with_normalizer(Some(BertNormalizer::default()))
            .map_err(err)?;
        inner.with_pre_tokenizer(Some(BertPreTokenizer));
        inner
            .add_special_tokens(vec![
                AddedToken::from("[PAD]", true),
                AddedToken::from("[UNK]", true),
            ])
            .map_err(err)?;
        Ok(TextTokenizer {
            inner,
            max_len,
            eos: None,
        })
    }

    /// Loads `tokenizer.json` (grifdata's, or any Hugging Face fast tokenizer: its
    /// post-processor adds the special tokens, as CLIP's start- and end-of-text). A
    /// `<|endoftext|>` token, when the vocabulary has one, stays last in a cut sequence.
    pub fn load(path: &Path, max_len: usize) -> Result<Self> {
        let mut inner = Tokenizer::from_file(path)
            .map_err(|e| TrainError::Tokenizer(format!("{}: {e}", path.display())))?;
        // A saved tokenizer may pad every text to its model's length; `encode` pads and cuts
        // itself (to `max_len`, and batches to their longest row).
        inner.with_padding(None);
        inner
            .with_truncation(None)
            .map_err(|e| TrainError::Tokenizer(format!("{}: {e}", path.display())))?;
        let eos = inner.token_to_id("<|endoftext|>");
        Ok(TextTokenizer {
            inner,
            max_len,
            eos,
        })
    }

    /// Saves `tokenizer.json`.
    pub fn save(&self, path: &Path) -> Result<()> {
        self.inner.save(path, true).map_err(err)
    }

    /// Vocabulary size.
    #[must_use]
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// Token ids padded with 0 to `max_len` (cut when longer), and the real length.
    pub fn encode(&self, text: &str) -> Result<(Vec<u32>, usize)> {
        let enc = self.inner.encode(text, true).map_err(err)?;
        let all = enc.get_ids();
        let mut ids: Vec<u32> = all.iter().copied().take(self.max_len).collect();
        if let (Some(eos), true) = (self.eos, all.len() > self.max_len)
            && all.last() == Some(&eos)
        {
            ids[self.max_len - 1] = eos;
        }
        let len = ids.len().max(1);
        if ids.is_empty() {
            ids.push(1);
        }
        ids.resize(self.max_len, 0);
        Ok((ids, len))
    }
}

/// Lowercased words and punctuation marks, as the BERT normalizer and pre-tokenizer split them.
fn words(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    for c in text.chars().flat_map(char::to_lowercase) {
        if c.is_whitespace() || c.is_ascii_punctuation() {
            if !word.is_empty() {
                out.push(std::mem::take(&mut word));
            }
            if c.is_ascii_punctuation() {
                out.push(c.to_string());
            }
        } else {
            word.push(c);
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out
}

/// grif-small's tokenizer, trained on the training tasks' instructions and their
/// paraphrases, in task order.
pub(crate) fn dataset_tokenizer(
    tasks: &[String],
    train_tasks: &HashSet<u64>,
    variants: &HashMap<u64, Vec<String>>,
    vocab: usize,
) -> Result<TextTokenizer> {
    let mut corpus: Vec<String> = Vec::new();
    let mut sorted: Vec<u64> = train_tasks.iter().copied().collect();
    sorted.sort_unstable();
    for t in &sorted {
        corpus.push(tasks[*t as usize].clone());
        corpus.extend(variants.get(t).cloned().unwrap_or_default());
    }
    TextTokenizer::train(&corpus, vocab, 16)
}

/// The text a sample shows: the original or one of its paraphrases, uniformly over all of
/// them when `rate` is `None`, else a paraphrase with chance `rate`.
pub(crate) fn pick_text<'a>(
    original: &'a str,
    variants: &'a [String],
    rate: Option<f64>,
    rng: &mut Rng,
) -> &'a str {
    if variants.is_empty() {
        return original;
    }
    match rate {
        None => {
            let pick = rng.below(variants.len() as u64 + 1) as usize;
            if pick == 0 {
                original
            } else {
                &variants[pick - 1]
            }
        }
        Some(rate) if rng.unit() < rate => &variants[rng.below(variants.len() as u64) as usize],
        Some(_) => original,
    }
}

/// Cuts `batch x max_len` token rows to the longest real length in the batch (padding
/// columns only: results are unchanged, the text tower does less work).
pub(crate) fn trim_tokens(tokens: &mut Vec<u32>, lens: &[usize], max_len: usize) {
    let l = lens.iter().copied().max().unwrap_or(1).clamp(1, max_len);
    if l == max_len {
        return;
    }
    let rows = lens.len();
    let mut out = Vec::with_capacity(rows * l);
    for r in 0..rows {
        out.extend_from_slice(&tokens[r * max_len..r * max_len + l]);
    }
    *tokens = out;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vocabulary_is_deterministic_and_unseen_words_fall_back_to_characters() {
        let corpus: Vec<String> = [
            "put the cup in the bowl",
            "Open the drawer.",
            "put the bowl in the sink",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        let a = TextTokenizer::train(&corpus, 2000, 16).unwrap();
        let b = TextTokenizer::train(&corpus, 2000, 16).unwrap();
        let dir = tempfile::tempdir().unwrap();
        a.save(&dir.path().join("a.json")).unwrap();
        b.save(&dir.path().join("b.json")).unwrap();
        assert_eq!(
            std::fs::read(dir.path().join("a.json")).unwrap(),
            std::fs::read(dir.path().join("b.json")).unwrap()
        );
        let (ids, len) = a.encode("Put the CUP in the bowl").unwrap();
        assert_eq!(len, 6);
        assert!(ids[..len].iter().all(|i| *i > 1), "{ids:?}");
        assert!(ids[len..].iter().all(|i| *i == 0));
        // "cupboard" was never seen: characters, not [UNK].
        let (ids, len) = a.encode("cupboard").unwrap();
        assert!(len > 1 && ids[..len].iter().all(|i| *i != 1), "{ids:?}");
        // A tokenizer file that pads to a fixed length still gives the real length.
        let mut padded = TextTokenizer::train(&corpus, 2000, 16).unwrap();
        padded.inner.with_padding(Some(tokenizers::PaddingParams {
            strategy: tokenizers::PaddingStrategy::Fixed(12),
            ..Default::default()
        }));
        padded.save(&dir.path().join("padded.json")).unwrap();
        let loaded = TextTokenizer::load(&dir.path().join("padded.json"), 16).unwrap();
        assert_eq!(loaded.encode("open the drawer").unwrap().1, 3);
        let loaded = TextTokenizer::load(&dir.path().join("a.json"), 16).unwrap();
        assert_eq!(
            loaded.encode("open the drawer").unwrap(),
            a.encode("open the drawer").unwrap()
        );
    }
}
