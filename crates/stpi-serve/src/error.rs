//! The server's errors: refusals at start-up ([`ServeError`]) and the per-request ones that go
//! back to the client as a text frame ([`RequestError`]), the connection staying open.

use std::path::PathBuf;

use stpi_train::error::TrainError;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// An observation mapping file that cannot be used.
    #[error("{}: {message}", path.display())]
    Mapping { path: PathBuf, message: String },
    #[error("cannot listen on {address}: {message}")]
    Bind { address: String, message: String },
    #[error(transparent)]
    Policy(#[from] TrainError),
}

/// Why one request got no actions; its text is what the client receives.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error("observation key {key:?} is missing")]
    Missing { key: String },
    #[error("observation key {key:?}: expected {expected}, found {found}")]
    Key {
        key: String,
        expected: String,
        found: String,
    },
    #[error(
        "the request is not msgpack ({0}); expected an observation dict packed with \
         openpi-client's msgpack_numpy"
    )]
    Undecodable(String),
    #[error("the request is {0}; expected an observation dict")]
    NotADict(String),
    #[error("a text frame; expected a binary msgpack frame")]
    Text,
    #[error("the request is over the server's limit of {limit} bytes ({detail})")]
    TooLarge { limit: usize, detail: String },
    #[error("inference failed: {0}")]
    Inference(String),
}

impl RequestError {
    pub fn key(key: &str, expected: &str, found: String) -> Self {
        RequestError::Key {
            key: key.into(),
            expected: expected.into(),
            found,
        }
    }
}
