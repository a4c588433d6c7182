//! The text tokenizer: WordPiece trained with the `tokenizers` crate on the dataset's
//! instructions and paraphrases (BERT normalizer: lowercase, accents stripped; BERT
//! pre-tokenizer: whitespace and punctuation). `[PAD]` is id 0, `[UNK]` id 1.

use std::path::Path;

use tokenizers::models::wordpiece::{WordPiece, WordPieceTrainer};
use tokenizers::normalizers::bert::BertNormalizer;
use tokenizers::pre_tokenizers::bert::BertPreTokenizer;
use tokenizers::{AddedToken, Tokenizer};

use crate::error::{Result, TrainError};

/// A trained tokenizer with a fixed sequence length.
pub struct TextTokenizer {
    inner: Tokenizer,
    /// Tokens per sequence.
    pub max_len: usize,
}

fn err(e: impl std::fmt::Display) -> TrainError {
    TrainError::Tokenizer(e.to_string())
}

impl TextTokenizer {
    /// Trains on `corpus` with at most `vocab` tokens.
    pub fn train(corpus: &[String], vocab: usize, max_len: usize) -> Result<Self> {
        let mut inner = Tokenizer::new(WordPiece::default());
        inner
            .with_normalizer(Some(BertNormalizer::default()))
            .map_err(err)?;
        inner.with_pre_tokenizer(Some(BertPreTokenizer));
        let mut trainer: tokenizers::models::TrainerWrapper = WordPieceTrainer::builder()
            .vocab_size(vocab)
            .min_frequency(1)
            .show_progress(false)
            .special_tokens(vec![
                AddedToken::from("[PAD]", true),
                AddedToken::from("[UNK]", true),
            ])
            .build()
            .into();
        inner.train(&mut trainer, corpus.iter()).map_err(err)?;
        Ok(TextTokenizer { inner, max_len })
    }

    /// Loads `tokenizer.json`.
    pub fn load(path: &Path, max_len: usize) -> Result<Self> {
        Ok(TextTokenizer {
            inner: Tokenizer::from_file(path).map_err(err)?,
            max_len,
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
        let enc = self.inner.encode(text, false).map_err(err)?;
        let mut ids: Vec<u32> = enc.get_ids().iter().copied().take(self.max_len).collect();
        let len = ids.len().max(1);
        if ids.is_empty() {
            ids.push(1);
        }
        ids.resize(self.max_len, 0);
        Ok((ids, len))
    }
}
