//! A minimal blocking client of the protocol, for `stpi-bench serve`: the same frames
//! openpi-client sends, without Python in the measurement.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};

use rmpv::Value;
use tungstenite::protocol::Role;
use tungstenite::{Message, WebSocket};

use crate::numpy::{f32_array, map, pack, u8_array};

pub struct Client {
    ws: WebSocket<TcpStream>,
    /// The metadata frame's msgpack bytes.
    pub metadata: Vec<u8>,
}

impl Client {
    /// Connects and reads the metadata frame.
    pub fn connect(address: SocketAddr) -> Result<Self, String> {
        let mut stream = TcpStream::connect(address).map_err(|e| e.to_string())?;
        stream.set_nodelay(true).map_err(|e| e.to_string())?;
        write!(
            stream,
            "GET / HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
             Sec-WebSocket-Key: c3RwaS1zZXJ2ZS1iZW5jaA==\r\nSec-WebSocket-Version: 13\r\n\r\n"
        )
        .map_err(|e| e.to_string())?;
        let mut head = Vec::new();
        let mut byte = [0u8];
        // Byte by byte, so nothing after the head is taken from the websocket's frames.
        while !head.ends_with(b"\r\n\r\n") {
            stream.read_exact(&mut byte).map_err(|e| e.to_string())?;
            head.push(byte[0]);
        }
        if !head.starts_with(b"HTTP/1.1 101") {
            return Err(String::from_utf8_lossy(&head).into_owned());
        }
        let mut ws = WebSocket::from_raw_socket(stream, Role::Client, None);
        let metadata = match ws.read().map_err(|e| e.to_string())? {
            Message::Binary(b) => b.to_vec(),
            other => return Err(format!("metadata frame: {other:?}")),
        };
        Ok(Client { ws, metadata })
    }

    /// Sends one request and returns the reply's bytes (binary) or text (an error).
    pub fn request(&mut self, bytes: Vec<u8>) -> Result<Vec<u8>, String> {
        self.ws
            .send(Message::binary(bytes))
            .map_err(|e| e.to_string())?;
        match self.ws.read().map_err(|e| e.to_string())? {
            Message::Binary(b) => Ok(b.to_vec()),
            Message::Text(t) => Err(t.to_string()),
            other => Err(format!("{other:?}")),
        }
    }
}

/// A LIBERO-keyed observation (openpi's example: two 224² uint8 images, an 8-dim state), packed
/// as openpi-client packs it; the pixels vary with `seed`.
pub fn libero_observation(seed: u64, prompt: &str) -> Vec<u8> {
    let image = |salt: u64| {
        let data: Vec<u8> = (0..224 * 224 * 3u64)
            .map(|i| (i.wrapping_mul(2_654_435_761) ^ seed ^ salt) as u8)
            .collect();
        u8_array(data, &[224, 224, 3])
    };
    pack(&map(vec![
        ("observation/image", image(1)),
        ("observation/wrist_image", image(2)),
        ("observation/state", f32_array(&[0.1; 8], &[8])),
        ("prompt", Value::from(prompt)),
    ]))
}
