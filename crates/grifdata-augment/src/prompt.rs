//! The paraphrase prompt: a plain template file with `{n}` and `{instruction}`, hashed into
//! every cache key so that changing the prompt never reuses old answers.

use std::path::Path;

use crate::error::{AugmentError, Result};

/// The paper's prompt, `prompts/paraphrase.txt`, embedded.
pub const DEFAULT_PROMPT: &str = include_str!("../../../prompts/paraphrase.txt");

/// A loaded prompt template.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PromptTemplate {
    text: String,
    hash: String,
}

impl PromptTemplate {
    /// Parses a template; it must mention `{n}` and `{instruction}`.
    pub fn new(text: &str) -> Result<Self> {
        for placeholder in ["{n}", "{instruction}"] {
            if !text.contains(placeholder) {
                return Err(AugmentError::Prompt(format!(
                    "the prompt template has no {placeholder} placeholder; add it where the {} goes",
                    if placeholder == "{n}" {
                        "number of variations"
                    } else {
                        "instruction"
                    }
                )));
            }
        }
        Ok(Self {
            text: text.to_owned(),
            hash: grifdata_format::content_hash(text.as_bytes()),
        })
    }

    /// The embedded default.
    ///
    /// # Panics
    /// Never: the embedded prompt has both placeholders (tested).
    #[must_use]
    pub fn paper_default() -> Self {
        #[allow(clippy::expect_used, reason = "the embedded prompt is tested to parse")]
        Self::new(DEFAULT_PROMPT).expect("the embedded prompt is valid")
    }

    /// Reads a template file.
    pub fn from_file(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            AugmentError::Prompt(format!("cannot read prompt file {}: {e}", path.display()))
        })?;
        Self::new(&text)
    }

    /// `sha256:` of the template text.
    #[must_use]
    pub fn hash(&self) -> &str {
        &self.hash
    }

    /// The prompt asking for `n` variations of `instruction`.
    #[must_use]
    pub fn render(&self, instruction: &str, n: usize) -> String {
        self.text
            .replace("{n}", &n.to_string())
            .replace("{instruction}", instruction)
            .trim_end()
            .to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_small_model_prompt_in_prompts_is_a_valid_template() {
        let prompt =
            PromptTemplate::new(include_str!("../../../prompts/paraphrase-small-model.txt"))
                .unwrap();
        let text = prompt.render("open the drawer", 5);
        assert!(text.ends_with("Instruction: open the drawer"), "{text}");
        assert_ne!(prompt.hash(), PromptTemplate::paper_default().hash());
    }

    #[test]
    fn default_is_the_papers_prompt() {
        let prompt = PromptTemplate::paper_default();
        assert_eq!(
            prompt.render("open the drawer", 5),
            "Generate 5 variations of the following command: open the drawer\nNumber them like 1. 2. 3.\nBe concise and use synonyms."
        );
        assert!(prompt.hash().starts_with("sha256:"));
    }

    #[test]
    fn templates_need_both_placeholders() {
        assert!(PromptTemplate::new("paraphrase {instruction}").is_err());
        let other = PromptTemplate::new("{n} ways to say {instruction}").unwrap();
        assert_ne!(other.hash(), PromptTemplate::paper_default().hash());
    }
}
