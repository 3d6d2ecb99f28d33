//! The one error type of the crate. Every variant says where the problem is (file, episode,
//! frame, field) so that a user with a broken dataset can find the bad byte without a debugger.

use std::fmt;
use std::path::{Path, PathBuf};

/// How an episode is named in its dataset: LeRobot uses an index; RLDS names it by its
/// `episode_metadata/file_path` string and ScanNet by its scene id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(untagged)]
pub enum EpisodeKey {
    Index(u64),
    Name(String),
}

impl fmt::Display for EpisodeKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EpisodeKey::Index(i) => write!(f, "{i}"),
            EpisodeKey::Name(p) => write!(f, "{p:?}"),
        }
    }
}

/// Where in a dataset something was found. Built with the `at`/`episode`/`frame`/`field`
/// helpers so call sites read like the sentence they produce.
#[derive(Debug, Clone, PartialEq)]
pub struct Location {
    pub file: PathBuf,
    pub episode: Option<EpisodeKey>,
    pub frame: Option<usize>,
    /// 1-based line in a text file (JSONL, PLY header, pose txt).
    pub line: Option<usize>,
    pub field: Option<String>,
}

impl Location {
    pub fn at(file: impl AsRef<Path>) -> Self {
        Location {
            file: file.as_ref().to_path_buf(),
            episode: None,
            frame: None,
            line: None,
            field: None,
        }
    }

    pub fn episode(mut self, key: EpisodeKey) -> Self {
        self.episode = Some(key);
        self
    }

    pub fn frame(mut self, frame: usize) -> Self {
        self.frame = Some(frame);
        self
    }

    pub fn line(mut self, line: usize) -> Self {
        self.line = Some(line);
        self
    }

    pub fn field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(e) = &self.episode {
            write!(f, ", episode {e}")?;
        }
        if let Some(i) = self.frame {
            write!(f, ", frame {i}")?;
        }
        if let Some(l) = self.line {
            write!(f, ", line {l}")?;
        }
        if let Some(name) = &self.field {
            write!(f, ", field `{name}`")?;
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{at}: cannot read: {source}")]
    Io {
        at: Box<Location>,
        #[source]
        source: std::io::Error,
    },
    /// The bytes do not parse as the format they claim to be (JSON, protobuf, PLY, parquet, …).
    #[error("{at}: malformed {format}: {detail}")]
    Malformed {
        at: Box<Location>,
        format: &'static str,
        detail: String,
    },
    /// The data parses but breaks a rule of the format or of SPEC §5.
    #[error("{at}: expected {expected}, found {found}")]
    Invalid {
        at: Box<Location>,
        expected: String,
        found: String,
    },
    #[error("{at}: CRC mismatch in {what} (stored {stored:#010x}, computed {computed:#010x})")]
    Crc {
        at: Box<Location>,
        what: &'static str,
        stored: u32,
        computed: u32,
    },
    #[error("{at}: {what} is not supported{hint}")]
    Unsupported {
        at: Box<Location>,
        what: String,
        hint: String,
    },
    /// A config file that does not read: the error names its file, line and field.
    #[error(transparent)]
    Config(#[from] stpi_config::ConfigError),
}

impl DataError {
    pub fn io(at: Location, source: std::io::Error) -> Self {
        DataError::Io {
            at: Box::new(at),
            source,
        }
    }

    pub fn malformed(at: Location, format: &'static str, detail: impl fmt::Display) -> Self {
        DataError::Malformed {
            at: Box::new(at),
            format,
            detail: detail.to_string(),
        }
    }

    pub fn invalid(at: Location, expected: impl Into<String>, found: impl Into<String>) -> Self {
        DataError::Invalid {
            at: Box::new(at),
            expected: expected.into(),
            found: found.into(),
        }
    }
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;

/// Reads a whole file, naming it in the error.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| DataError::io(Location::at(path), e))
}

/// Reads a whole UTF-8 text file, naming it in the error.
pub fn read_text(path: &Path) -> Result<String> {
    let bytes = read_file(path)?;
    String::from_utf8(bytes).map_err(|e| DataError::malformed(Location::at(path), "UTF-8 text", e))
}

/// Parses a JSON document, reporting serde's line and column with the file name.
pub fn parse_json<T: serde::de::DeserializeOwned>(path: &Path, text: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| DataError::malformed(Location::at(path), "JSON", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn location_reads_as_a_sentence() {
        let at = Location::at("ds/meta/subtasks.jsonl")
            .episode(EpisodeKey::Index(3))
            .frame(17)
            .field("subtasks[1].end_frame");
        let err = DataError::invalid(at, "end_frame <= 40", "52");
        assert_eq!(
            err.to_string(),
            "ds/meta/subtasks.jsonl, episode 3, frame 17, field `subtasks[1].end_frame`: \
             expected end_frame <= 40, found 52"
        );
    }

    #[test]
    fn file_path_keys_are_quoted() {
        let at = Location::at("x.tfrecord").episode(EpisodeKey::Name("/a/success/b.h5".into()));
        assert_eq!(at.to_string(), "x.tfrecord, episode \"/a/success/b.h5\"");
    }
}
