//! The listener and one thread per connection, speaking openpi's websocket policy protocol
//! (`openpi_client.websocket_client_policy`): a msgpack metadata frame on connect, then per
//! binary request (an observation dict) one binary reply (the action chunk and the plan) or
//! one text frame with the error, after which the connection goes on. Before the websocket
//! handshake the HTTP request is read here: `GET /healthz` is answered 200 as openpi's server
//! does, and with an API key set the `Authorization: Api-Key …` header is checked.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::{Arc, mpsc};
use std::thread;
use std::time::{Duration, Instant};

use rmpv::Value;
use tungstenite::protocol::frame::CloseFrame;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::{Role, WebSocketConfig};
use tungstenite::{Message, WebSocket};

use crate::error::{RequestError, ServeError};
use crate::numpy::{kind, map, pack};
use crate::observation::Mapping;
use crate::protocol::{Info, Request, classify, reply};
use crate::session::Session;
use crate::worker::{self, Job};

/// How the server treats requests.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    pub mapping: Mapping,
    /// Required in `Authorization: Api-Key <key>` when set.
    pub api_key: Option<String>,
    /// A websocket message larger than this is refused (and the connection closed with 1009).
    pub max_request_bytes: usize,
    /// T: Euler steps per chunk.
    pub steps: usize,
    /// Each connection's plan i samples its noise from `seed + i`.
    pub seed: u64,
}

struct Shared {
    options: ServeOptions,
    info: Info,
    /// The metadata frame, packed once.
    metadata: Vec<u8>,
    jobs: mpsc::Sender<Job>,
}

pub struct Server {
    listener: TcpListener,
    shared: Arc<Shared>,
}

/// The longest HTTP request head read before the handshake.
const MAX_HEAD: usize = 16 << 10;
/// How long a client may take to send its HTTP request.
const HEAD_TIMEOUT: Duration = Duration::from_secs(10);

impl Server {
    /// Listens on `address` with `policy` on `device` (opened by the caller).
    pub fn bind(
        address: &str,
        policy: stpi_train::policy::Policy,
        device: burn::tensor::Device,
        options: ServeOptions,
    ) -> Result<Self, ServeError> {
        let (mapping, dropped) = options.mapping.fit_views(policy.views());
        if !dropped.is_empty() {
            eprintln!(
                "stpi-serve: the model observes {} view(s); ignoring the image keys {dropped:?}",
                policy.views()
            );
        }
        let options = ServeOptions { mapping, ..options };
        let info = Info::of(&policy, &options);
        let listener = TcpListener::bind(address).map_err(|e| ServeError::Bind {
            address: address.into(),
            message: e.to_string(),
        })?;
        let metadata = pack(&info.metadata());
        let jobs = worker::spawn(policy, device, options.steps);
        Ok(Server {
            listener,
            shared: Arc::new(Shared {
                options,
                info,
                metadata,
                jobs,
            }),
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Accepts connections until the process ends.
    pub fn run(self) -> ! {
        loop {
            let Ok((stream, peer)) = self.listener.accept() else {
                continue;
            };
            let shared = Arc::clone(&self.shared);
            let spawned = thread::Builder::new()
                .name(format!("stpi-serve {peer}"))
                .spawn(move || connection(stream, peer, &shared));
            if let Err(e) = spawned {
                eprintln!("{peer}: no thread for the connection: {e}");
            }
        }
    }
}

fn connection(mut stream: TcpStream, peer: SocketAddr, shared: &Shared) {
    let _ = stream.set_read_timeout(Some(HEAD_TIMEOUT));
    let _ = stream.set_nodelay(true);
    let Some((head, tail)) = read_head(&mut stream) else {
        return;
    };
    let accept = match route(&head, shared.options.api_key.as_deref()) {
        Route::Websocket { accept } => accept,
        Route::Respond(status, body) => {
            let _ = write!(
                stream,
                "HTTP/1.1 {status}\r\nContent-Type: text/plain\r\nContent-Length: {}\r\n\
                 Connection: close\r\n\r\n{body}",
                body.len()
            );
            return;
        }
    };
    let switched = write!(
        stream,
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Accept: {accept}\r\n\r\n"
    );
    if switched.is_err() || stream.set_read_timeout(None).is_err() {
        return;
    }
    let limit = shared.options.max_request_bytes;
    let config = WebSocketConfig::default()
        .max_message_size(Some(limit))
        .max_frame_size(Some(limit));
    let mut ws = WebSocket::from_partially_read(stream, tail, Role::Server, Some(config));
    eprintln!("{peer}: connected");
    if ws.send(Message::binary(shared.metadata.clone())).is_ok() {
        requests(&mut ws, shared);
    }
    eprintln!("{peer}: closed");
}

/// The HTTP head and the bytes read past it, or `None` when the client sends no complete
/// head in time.
fn read_head(stream: &mut TcpStream) -> Option<(Vec<u8>, Vec<u8>)> {
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 1024];
    loop {
        if let Some(end) = head.windows(4).position(|w| w == b"\r\n\r\n") {
            let tail = head.split_off(end + 4);
            return Some((head, tail));
        }
        if head.len() > MAX_HEAD {
            return None;
        }
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => return None,
            Ok(n) => head.extend_from_slice(&buf[..n]),
        }
    }
}

enum Route {
    /// A websocket upgrade, with the handshake's `Sec-WebSocket-Accept`.
    Websocket {
        accept: String,
    },
    Respond(&'static str, &'static str),
}

fn route(head: &[u8], api_key: Option<&str>) -> Route {
    let mut headers = [httparse::EMPTY_HEADER; 64];
    let mut request = httparse::Request::new(&mut headers);
    if request.parse(head).is_err() {
        return Route::Respond("400 Bad Request", "malformed HTTP request\n");
    }
    if request
        .path
        .is_some_and(|p| p.split('?').next() == Some("/healthz"))
    {
        return Route::Respond("200 OK", "OK\n");
    }
    let header = |name: &str| {
        request
            .headers
            .iter()
            .find(|h| h.name.eq_ignore_ascii_case(name))
            .and_then(|h| std::str::from_utf8(h.value).ok())
    };
    if let Some(key) = api_key
        && header("authorization").and_then(|v| v.strip_prefix("Api-Key ")) != Some(key)
    {
        return Route::Respond(
            "401 Unauthorized",
            "expected the header `Authorization: Api-Key <key>` with the server's key\n",
        );
    }
    let upgrade = header("upgrade").is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
    match (request.method, upgrade, header("sec-websocket-key")) {
        (Some("GET"), true, Some(key)) => Route::Websocket {
            accept: accept_key(key.trim()),
        },
        _ => Route::Respond(
            "426 Upgrade Required",
            "expected a websocket connection (openpi's policy protocol) or GET /healthz\n",
        ),
    }
}

/// RFC 6455 §4.2.2: base64(SHA-1(key + the protocol's GUID)).
fn accept_key(key: &str) -> String {
    const GUID: &str = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";
    let digest = sha1_smol::Sha1::from(format!("{key}{GUID}"))
        .digest()
        .bytes();
    base64(&digest)
}

fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for chunk in bytes.chunks(3) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (i, &b)| n | u32::from(b) << (16 - 8 * i));
        for i in 0..4 {
            out.push(if i <= chunk.len() {
                ALPHABET[(n >> (18 - 6 * i) & 63) as usize] as char
            } else {
                '='
            });
        }
    }
    out
}

/// Answers requests until the client closes the connection or it breaks.
fn requests(ws: &mut WebSocket<TcpStream>, shared: &Shared) {
    let mut session = Session::new(shared.info.window, shared.info.views);
    let mut prev_total: Option<Duration> = None;
    loop {
        let message = match ws.read() {
            Ok(message) => message,
            Err(tungstenite::Error::Capacity(e)) => {
                let error = RequestError::TooLarge {
                    limit: shared.options.max_request_bytes,
                    detail: e.to_string(),
                };
                // The rest of the message is still unread on the socket, so the stream cannot
                // go on: the error, then a close with "message too big".
                let _ = ws.send(Message::text(error.to_string()));
                let _ = ws.close(Some(CloseFrame {
                    code: CloseCode::Size,
                    reason: "request over the size limit".into(),
                }));
                let _ = ws.flush();
                drain(ws.get_mut(), shared.options.max_request_bytes);
                return;
            }
            Err(_) => return,
        };
        let start = Instant::now();
        let answer = match message {
            Message::Binary(bytes) => answer(&bytes, &mut session, shared, prev_total),
            Message::Text(_) => Err(RequestError::Text),
            Message::Close(_) => return,
            _ => continue,
        };
        let sent = match answer {
            Ok(value) => ws.send(Message::binary(pack(&value))),
            Err(error) => ws.send(Message::text(error.to_string())),
        };
        if sent.is_err() {
            return;
        }
        prev_total = Some(start.elapsed());
    }
}

/// Reads and drops what the client still sends, up to `limit` bytes or a second of quiet:
/// closing a socket with unread input resets the connection, and the client would lose the
/// error and the close frame before reading them.
fn drain(stream: &mut TcpStream, limit: usize) {
    let _ = stream.set_read_timeout(Some(Duration::from_secs(1)));
    let mut buf = vec![0u8; 64 << 10];
    let mut total = 0;
    while total <= limit {
        match stream.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => total += n,
        }
    }
}

/// The reply to one binary request.
fn answer(
    bytes: &[u8],
    session: &mut Session,
    shared: &Shared,
    prev_total: Option<Duration>,
) -> Result<Value, RequestError> {
    let mut rest = bytes;
    let value = rmpv::decode::read_value(&mut rest)
        .map_err(|e| RequestError::Undecodable(e.to_string()))?;
    if !rest.is_empty() {
        return Err(RequestError::Undecodable(format!(
            "{} bytes after the first value",
            rest.len()
        )));
    }
    let Value::Map(entries) = value else {
        return Err(RequestError::NotADict(kind(&value)));
    };
    match classify(&entries) {
        Request::Reset => {
            session.reset();
            return Ok(map(vec![("reset", Value::Boolean(true))]));
        }
        Request::Control(ctrl) => {
            session.reset();
            let ack = if matches!(ctrl.as_str(), "episode_start" | "episode_end") {
                ctrl
            } else {
                "ignored".into()
            };
            return Ok(map(vec![("__ack__", Value::from(ack))]));
        }
        Request::ResetAndObserve => session.reset(),
        Request::Observe => {}
    }
    let observed = shared.options.mapping.decode(&entries)?;
    let window = session.observe(observed);
    let seed = shared.options.seed.wrapping_add(session.plans);
    let (tx, rx) = mpsc::channel();
    let job = Job {
        window,
        seed,
        reply: tx,
    };
    let lost = || RequestError::Inference("the inference thread has stopped".into());
    shared.jobs.send(job).map_err(|_| lost())?;
    let timed = rx
        .recv()
        .map_err(|_| lost())?
        .map_err(RequestError::Inference)?;
    let index = session.plans;
    session.plans += 1;
    Ok(reply(&shared.info, &timed, prev_total, index))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_handshake_key_is_rfc_6455s() {
        // RFC 6455 §1.3's example.
        assert_eq!(
            accept_key("dGhlIHNhbXBsZSBub25jZQ=="),
            "s3pPLMBiTxaQ9kYGzzhZRbK+xOo="
        );
        assert_eq!(base64(b"ab"), "YWI=");
        assert_eq!(base64(b"a"), "YQ==");
    }

    #[test]
    fn health_checks_and_keys_are_answered_before_the_upgrade() {
        let upgrade = "GET / HTTP/1.1\r\nUpgrade: websocket\r\nSec-WebSocket-Key: k\r\n";
        let head = |extra: &str| format!("{upgrade}{extra}\r\n");
        let health = b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n";
        assert!(matches!(
            route(health, Some("s")),
            Route::Respond("200 OK", _)
        ));
        let keyed = head("Authorization: Api-Key s\r\n");
        assert!(matches!(
            route(keyed.as_bytes(), Some("s")),
            Route::Websocket { .. }
        ));
        let wrong = head("Authorization: Api-Key t\r\n");
        assert!(
            matches!(route(wrong.as_bytes(), Some("s")), Route::Respond(s, _) if s.starts_with("401"))
        );
        assert!(matches!(
            route(head("").as_bytes(), None),
            Route::Websocket { .. }
        ));
        let plain = b"GET / HTTP/1.1\r\n\r\n";
        assert!(matches!(route(plain, None), Route::Respond(s, _) if s.starts_with("426")));
    }
}
