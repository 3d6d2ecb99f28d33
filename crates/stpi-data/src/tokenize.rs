//! Text → token ids for the two text parts of the sequence (SPEC §3.5): the instruction
//! `"Task: {instruction};\n"` with BOS first, and one caption per sub-task prompt, the
//! description followed by EOS. Both are fixed-width slots with a validity mask.

use std::path::{Path, PathBuf};

use tokenizers::Tokenizer;

use crate::error::{DataError, Location, Result, read_file};

/// A fixed-width run of token ids. Positions past the text hold PAD and are masked out.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct TokenSlot {
    pub ids: Vec<u32>,
    pub mask: Vec<bool>,
    /// Tokens of the text that did not fit and were dropped (0 when it fitted). Reported rather
    /// than hidden: a truncated instruction or caption changes what the model is trained on.
    pub truncated: usize,
}

impl TokenSlot {
    /// Valid tokens in the slot.
    pub fn len(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn build(tokens: Vec<u32>, width: usize, pad: u32, truncated: usize) -> Self {
        let valid = tokens.len();
        let mut ids = tokens;
        ids.resize(width, pad);
        let mask = (0..width).map(|i| i < valid).collect();
        TokenSlot {
            ids,
            mask,
            truncated,
        }
    }
}

/// A HF `tokenizer.json` (PaliGemma's in training) with its BOS/EOS/PAD ids.
pub struct TextTokenizer {
    inner: Tokenizer,
    path: PathBuf,
    pub bos: u32,
    pub eos: u32,
    pub pad: u32,
}

impl std::fmt::Debug for TextTokenizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TextTokenizer")
            .field("path", &self.path)
            .field("bos", &self.bos)
            .field("eos", &self.eos)
            .field("pad", &self.pad)
            .finish_non_exhaustive()
    }
}

impl TextTokenizer {
    /// Special tokens as PaliGemma's tokenizer names them.
    pub const BOS: &'static str = "<bos>";
    pub const EOS: &'static str = "<eos>";
    pub const PAD: &'static str = "<pad>";

    /// Loads `tokenizer.json`. The bytes are read here rather than by `Tokenizer::from_file` so
    /// that a missing file is an I/O error naming it, and a bad one a JSON error naming it.
    pub fn open(path: &Path) -> Result<Self> {
        let bytes = read_file(path)?;
        let mut inner = Tokenizer::from_bytes(&bytes)
            .map_err(|e| DataError::malformed(Location::at(path), "tokenizer JSON", e))?;
        // A file may carry its own truncation/padding settings; they would cut or pad silently
        // inside `encode`, so the slots below do both themselves.
        inner
            .with_truncation(None)
            .map_err(|e| DataError::malformed(Location::at(path), "tokenizer JSON", e))?;
        inner.with_padding(None);
        let special = |name: &str| {
            inner.token_to_id(name).ok_or_else(|| {
                DataError::invalid(
                    Location::at(path).field("added_tokens"),
                    format!("the special token {name}"),
                    "no such token",
                )
            })
        };
        let (bos, eos, pad) = (
            special(Self::BOS)?,
            special(Self::EOS)?,
            special(Self::PAD)?,
        );
        Ok(TextTokenizer {
            inner,
            path: path.to_path_buf(),
            bos,
            eos,
            pad,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Ids the tokenizer can produce (added tokens included): the model's embedding table must
    /// have at least this many rows.
    pub fn vocab_size(&self) -> usize {
        self.inner.get_vocab_size(true)
    }

    /// The tokens of `text` alone. Special tokens are never added by the tokenizer (PaliGemma's
    /// post-processor would prepend BOS); the slots place BOS and EOS where SPEC §3.5 says.
    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        self.inner
            .encode(text, false)
            .map(|e| e.get_ids().to_vec())
            .map_err(|e| {
                DataError::invalid(
                    Location::at(&self.path),
                    "text the tokenizer can encode",
                    format!("{text:?} ({e})"),
                )
            })
    }

    /// Token ids back to text, special tokens dropped.
    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.inner.decode(ids, true).map_err(|e| {
            DataError::invalid(
                Location::at(&self.path),
                "ids the tokenizer can decode",
                format!("{ids:?} ({e})"),
            )
        })
    }

    /// The instruction slot: BOS, then `"Task: {instruction};\n"`, padded or cut to `width`
    /// (`max_text_tokens`). Cutting keeps the start, which names the task.
    pub fn instruction(&self, instruction: &str, width: usize) -> Result<TokenSlot> {
        self.check_width(width, "max_text_tokens")?;
        let text = self.encode(&format!("Task: {instruction};\n"))?;
        let keep = text.len().min(width - 1);
        let mut tokens = Vec::with_capacity(width);
        tokens.push(self.bos);
        tokens.extend_from_slice(&text[..keep]);
        Ok(TokenSlot::build(tokens, width, self.pad, text.len() - keep))
    }

    /// The instruction slot under `state = "tokens"`: BOS, then `text` (`crate::state`'s
    /// π0.5 prompt), padded to `width`. Never cut: state tokens past the budget would be lost
    /// silently and a cut instruction is a text π0.5 never saw, so a text that does not fit is
    /// an error naming the budget.
    pub fn state_instruction(&self, text: &str, width: usize) -> Result<TokenSlot> {
        let mut tokens = vec![self.bos];
        tokens.extend(self.encode(text)?);
        if tokens.len() > width {
            return Err(DataError::invalid(
                Location::at("[model]").field("max_text_tokens"),
                format!(
                    "at least {} tokens for the instruction and its state ({text:?})",
                    tokens.len()
                ),
                width.to_string(),
            ));
        }
        Ok(TokenSlot::build(tokens, width, self.pad, 0))
    }

    /// A caption slot: the description's tokens, then EOS, padded or cut to `width`. A cut
    /// drops the tail of the description but keeps EOS last, so greedy decoding of a caption
    /// still learns to stop inside its slot.
    pub fn caption(&self, description: &str, width: usize) -> Result<TokenSlot> {
        self.check_width(width, "caption length")?;
        let text = self.encode(description)?;
        let keep = text.len().min(width - 1);
        let mut tokens = Vec::with_capacity(width);
        tokens.extend_from_slice(&text[..keep]);
        tokens.push(self.eos);
        Ok(TokenSlot::build(tokens, width, self.pad, text.len() - keep))
    }

    fn check_width(&self, width: usize, field: &str) -> Result<()> {
        match width {
            0 => Err(DataError::invalid(
                Location::at(&self.path).field(field),
                "a slot of at least 1 token (for BOS/EOS)",
                "0",
            )),
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture() -> TextTokenizer {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../datasets/tokenizer/tokenizer.json");
        TextTokenizer::open(&path).unwrap()
    }

    fn temp(name: &str, contents: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-tokenize-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, contents).unwrap();
        path
    }

    #[test]
    fn special_ids_are_gemmas() {
        let t = fixture();
        assert_eq!((t.pad, t.eos, t.bos), (0, 1, 2));
    }

    #[test]
    fn known_string_round_trips() {
        let t = fixture();
        let ids = t.encode("pick up the cup").unwrap();
        // Whole words of the fixture's training text are single tokens.
        assert_eq!(ids.len(), 4);
        assert_eq!(t.decode(&ids).unwrap(), "pick up the cup");
    }

    #[test]
    fn instruction_has_bos_first_and_is_padded() {
        let t = fixture();
        let slot = t.instruction("put the cup in the sink", 16).unwrap();
        let text = t.encode("Task: put the cup in the sink;\n").unwrap();
        assert_eq!(slot.ids.len(), 16);
        assert_eq!(slot.ids[0], t.bos);
        assert_eq!(&slot.ids[1..=text.len()], text.as_slice());
        assert_eq!(slot.len(), 1 + text.len());
        assert!(slot.mask[..=text.len()].iter().all(|&m| m));
        assert!(slot.mask[text.len() + 1..].iter().all(|&m| !m));
        assert!(slot.ids[text.len() + 1..].iter().all(|&id| id == t.pad));
        assert_eq!(slot.truncated, 0);
        assert_eq!(
            t.decode(&slot.ids).unwrap(),
            "Task: put the cup in the sink;\n"
        );
    }

    #[test]
    fn state_instruction_is_bos_then_the_text_and_never_cut() {
        let t = fixture();
        let text = crate::state::state_prompt("pick up the cup", &[0, 128, 255]);
        let ids = t.encode(&text).unwrap();
        let slot = t.state_instruction(&text, ids.len() + 3).unwrap();
        assert_eq!(slot.ids[0], t.bos);
        assert_eq!(&slot.ids[1..=ids.len()], ids.as_slice());
        assert_eq!(slot.len(), ids.len() + 1);
        assert!(slot.ids[ids.len() + 1..].iter().all(|&id| id == t.pad));
        let exact = t.state_instruction(&text, ids.len() + 1).unwrap();
        assert_eq!(exact.mask, vec![true; ids.len() + 1]);
        let err = t
            .state_instruction(&text, ids.len())
            .unwrap_err()
            .to_string();
        assert!(err.contains("field `max_text_tokens`"), "{err}");
        assert!(
            err.contains(&format!("at least {} tokens", ids.len() + 1)),
            "{err}"
        );
    }

    #[test]
    fn caption_ends_with_eos() {
        let t = fixture();
        let words = t.encode("pick up the cup").unwrap();
        let slot = t.caption("pick up the cup", 8).unwrap();
        assert_eq!(&slot.ids[..4], words.as_slice());
        assert_eq!(slot.ids[4], t.eos);
        assert_eq!(
            slot.mask,
            [true, true, true, true, true, false, false, false]
        );
        assert_eq!(&slot.ids[5..], &[t.pad; 3]);
        assert_eq!(slot.truncated, 0);
    }

    #[test]
    fn truncation_is_counted() {
        let t = fixture();
        let text = t.encode("Task: put the cup in the sink;\n").unwrap();
        let slot = t.instruction("put the cup in the sink", 4).unwrap();
        assert_eq!(slot.ids, [t.bos, text[0], text[1], text[2]]);
        assert_eq!(slot.mask, [true; 4]);
        assert_eq!(slot.truncated, text.len() - 3);

        let cap = t.caption("pick up the cup", 3).unwrap();
        let words = t.encode("pick up the cup").unwrap();
        assert_eq!(cap.ids, [words[0], words[1], t.eos]);
        assert_eq!(cap.truncated, 2);

        let exact = t.caption("pick up the cup", 5).unwrap();
        assert_eq!(exact.truncated, 0);
        assert_eq!(exact.ids[4], t.eos);
    }

    #[test]
    fn empty_slot_is_an_error() {
        let err = fixture().instruction("x", 0).unwrap_err().to_string();
        assert!(err.contains("max_text_tokens"), "{err}");
    }

    #[test]
    fn missing_file_names_it() {
        let err = TextTokenizer::open(Path::new("no/such/tokenizer.json"))
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("no/such/tokenizer.json: cannot read"),
            "{err}"
        );
    }

    #[test]
    fn malformed_json_names_the_file() {
        let path = temp("broken.json", "{\"model\": ");
        let err = TextTokenizer::open(&path).unwrap_err().to_string();
        assert!(err.starts_with(&path.display().to_string()), "{err}");
        assert!(err.contains("malformed tokenizer JSON"), "{err}");
    }

    #[test]
    fn missing_special_token_is_named() {
        // A valid tokenizer whose vocabulary has no <bos>.
        let json = r#"{"version":"1.0","truncation":null,"padding":null,"added_tokens":[],
            "normalizer":null,"pre_tokenizer":null,"post_processor":null,"decoder":null,
            "model":{"type":"WordLevel","vocab":{"<pad>":0,"<eos>":1,"a":2},"unk_token":"<pad>"}}"#;
        let path = temp("no_bos.json", json);
        let err = TextTokenizer::open(&path).unwrap_err().to_string();
        assert!(err.starts_with(&path.display().to_string()), "{err}");
        assert!(err.contains("<bos>"), "{err}");
    }
}
