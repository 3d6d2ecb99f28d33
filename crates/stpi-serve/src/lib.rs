//! A trained ST-π served over openpi's websocket policy protocol (`stpi-serve`), so that
//! robots and simulators driven by `openpi_client.websocket_client_policy.WebsocketClientPolicy`
//! run it unchanged.
//!
//! It owns the protocol (msgpack-numpy decoding, frames, errors as text), the observation
//! mapping from a client's keys to the model's views, state and instruction, and the
//! per-connection rolling window. The model runs through `stpi_train::policy` (the same plan
//! as `stpi-infer`'s); this crate parses no command line and names no backend.

pub mod client;
pub mod error;
pub mod numpy;
pub mod observation;
pub mod protocol;
pub mod server;
pub mod session;
pub mod worker;

pub use error::{RequestError, ServeError};
pub use observation::Mapping;
pub use server::{ServeOptions, Server};
