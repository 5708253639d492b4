//! PaliGemma prompt tokenisation on the `tokenizers` crate.
//!
//! openpi / LeRobot format: clean the task string (strip, `_` → space, newline → space), then
//! `[BOS] + encode(text) + encode("\n")`, right-padded with 0 to the prefix's token budget,
//! mask true on real tokens, truncated (with a warning) beyond it.

use std::path::Path;

use tokenizers::Tokenizer;

use crate::error::ModelError;

/// Token ids and mask of one prompt, padded to a fixed length.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PromptTokens {
    /// Ids, padded with 0.
    pub ids: Vec<u32>,
    /// True on real tokens.
    pub mask: Vec<bool>,
    /// Whether the prompt was cut to fit.
    pub truncated: bool,
}

/// A PaliGemma-style prompt tokenizer.
pub struct PromptTokenizer {
    tokenizer: Tokenizer,
    bos_id: u32,
    max_len: usize,
}

impl PromptTokenizer {
    /// BOS id of the PaliGemma vocabulary.
    pub const PALIGEMMA_BOS: u32 = 2;

    /// Wraps a loaded tokenizer.
    pub fn new(tokenizer: Tokenizer, bos_id: u32, max_len: usize) -> Self {
        Self {
            tokenizer,
            bos_id,
            max_len,
        }
    }

    /// Loads `tokenizer.json` (Hugging Face format), e.g. the file shipped beside a checkpoint.
    pub fn from_file(path: &Path, max_len: usize) -> Result<Self, ModelError> {
        if !path.exists() {
            return Err(ModelError::Tokenizer(format!(
                "{} not found: put the PaliGemma tokenizer.json next to the checkpoint",
                path.display()
            )));
        }
        let tokenizer = Tokenizer::from_file(path)
            .map_err(|e| ModelError::Tokenizer(format!("{}: {e}", path.display())))?;
        let bos = tokenizer
            .token_to_id("<bos>")
            .unwrap_or(Self::PALIGEMMA_BOS);
        Ok(Self::new(tokenizer, bos, max_len))
    }

    /// The prompt cleaning the references apply before tokenising.
    pub fn clean(task: &str) -> String {
        task.trim().replace('_', " ").replace('\n', " ")
    }

    /// Tokenises one task string into the fixed-length prompt.
    pub fn encode(&self, task: &str) -> Result<PromptTokens, ModelError> {
        let enc = |text: &str| -> Result<Vec<u32>, ModelError> {
            Ok(self
                .tokenizer
                .encode(text, false)
                .map_err(|e| ModelError::Tokenizer(format!("encoding {text:?}: {e}")))?
                .get_ids()
                .to_vec())
        };
        let mut ids = vec![self.bos_id];
        ids.extend(enc(&Self::clean(task))?);
        ids.extend(enc("\n")?);
        let truncated = ids.len() > self.max_len;
        if truncated {
            tracing::warn!(
                "prompt of {} tokens truncated to {}: {task:?}",
                ids.len(),
                self.max_len
            );
            ids.truncate(self.max_len);
        }
        let real = ids.len();
        ids.resize(self.max_len, 0);
        let mask = (0..self.max_len).map(|i| i < real).collect();
        Ok(PromptTokens {
            ids,
            mask,
            truncated,
        })
    }

    /// The underlying tokenizer (for decoding, vocabulary look-ups).
    pub fn inner(&self) -> &Tokenizer {
        &self.tokenizer
    }
}

/// A word-level tokenizer over `words` (ids 0..=3 reserved: pad, eos, bos, unk; `"\n"` gets
/// its own id), for tests and for small models trained on a task vocabulary.
pub fn word_level_tokenizer(words: &[&str]) -> Result<Tokenizer, ModelError> {
    use tokenizers::SplitDelimiterBehavior;
    use tokenizers::models::wordlevel::WordLevel;
    use tokenizers::pre_tokenizers::split::{Split, SplitPattern};
    let mut vocab = std::collections::HashMap::new();
    for (i, special) in ["<pad>", "<eos>", "<bos>", "<unk>", "\n"]
        .iter()
        .enumerate()
    {
        vocab.insert(special.to_string(), i as u32);
    }
    for w in words {
        let next = vocab.len() as u32;
        vocab.entry(w.to_string()).or_insert(next);
    }
    let model = WordLevel::builder()
        .vocab(vocab.into_iter().collect())
        .unk_token("<unk>".into())
        .build()
        .map_err(|e| ModelError::Tokenizer(e.to_string()))?;
    let mut tokenizer = Tokenizer::new(model);
    // Split on spaces, which are dropped; a lone newline stays a token of its own.
    let split = Split::new(
        SplitPattern::String(" ".into()),
        SplitDelimiterBehavior::Removed,
        false,
    )
    .map_err(|e| ModelError::Tokenizer(e.to_string()))?;
    tokenizer.with_pre_tokenizer(Some(split));
    Ok(tokenizer)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tok(max_len: usize) -> PromptTokenizer {
        let t = word_level_tokenizer(&["pick", "up", "the", "bowl"]).unwrap();
        PromptTokenizer::new(t, 2, max_len)
    }

    #[test]
    fn formats_bos_text_newline_and_pads() {
        let p = tok(8).encode(" pick_up the bowl\n").unwrap();
        // bos, pick, up, the, bowl, "\n", pad, pad
        assert_eq!(p.ids, [2, 5, 6, 7, 8, 4, 0, 0]);
        assert_eq!(p.mask, [true, true, true, true, true, true, false, false]);
        assert!(!p.truncated);
    }

    #[test]
    fn truncates_long_prompts() {
        let p = tok(3).encode("pick up the bowl").unwrap();
        assert_eq!(p.ids, [2, 5, 6]);
        assert!(p.truncated && p.mask.iter().all(|m| *m));
    }

    #[test]
    fn missing_file_is_a_clear_error() {
        let e = PromptTokenizer::from_file(Path::new("/nonexistent/tokenizer.json"), 48)
            .err()
            .unwrap();
        assert!(e.to_string().contains("/nonexistent/tokenizer.json"));
    }
}
