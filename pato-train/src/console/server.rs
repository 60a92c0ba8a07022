//! The console's web server: the page (HTML, CSS, JavaScript compiled into the binary) and one
//! WebSocket per open page, on plain threads (a few pages at most). A socket's text messages
//! are parsed into the console protocol and handed to the operator; the operator's state and
//! replies go out to every open page. A message that does not parse is answered with an error
//! on that socket and logged.
//!
//! HTTP/1.1 and WebSockets (RFC 6455) are implemented here, the little the console needs: a
//! web framework would change the features of crates that burn and polars share (serde_core,
//! log) and so rebuild the whole workspace.

use std::collections::HashMap;
use std::io::{BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use pato_core::fleet::ConsoleInput;
use pato_core::fleet::console_protocol::{ClientMessage, ProtocolError, ServerMessage};

const PAGE: &str = include_str!("page/index.html");
const SCRIPT: &str = include_str!("page/console.js");
pub(super) const STYLE: &str = include_str!("page/console.css");

/// Request heads beyond this are refused.
const MAX_HEAD: usize = 16 * 1024;
/// Messages beyond this close the socket (a state message is a few kB).
const MAX_MESSAGE: usize = 1 << 20;
const WEBSOCKET_GUID: &str = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11";

enum Outgoing {
    Text(Arc<str>),
    Pong(Vec<u8>),
    Close,
}

/// What the connections share.
pub struct Hub {
    inputs: Mutex<Sender<ConsoleInput>>,
    pages: Mutex<Vec<Sender<Outgoing>>>,
    hello: Mutex<Option<Arc<str>>>,
}

impl Hub {
    /// Sends `json` to every open page.
    pub fn publish(&self, json: Arc<str>) {
        self.pages.lock().expect("pages").retain(|p| p.send(Outgoing::Text(json.clone())).is_ok());
    }

    /// The first message every page gets, once the simulators are up.
    pub fn set_hello(&self, json: Arc<str>) {
        *self.hello.lock().expect("hello") = Some(json);
    }

    fn input(&self, input: ConsoleInput) -> bool {
        self.inputs.lock().expect("inputs").send(input).is_ok()
    }
}

/// The running server (its threads end with the process).
pub struct Server {
    pub address: SocketAddr,
    pub hub: Arc<Hub>,
}

impl Server {
    /// Binds `address` (port 0: any free port) and serves in the background.
    pub fn start(address: SocketAddr, inputs: Sender<ConsoleInput>) -> Result<Self> {
        let listener = TcpListener::bind(address).with_context(|| format!("binding the console to {address} (is the port in use? choose another with --port)"))?;
        let address = listener.local_addr().context("reading the console's address")?;
        let hub = Arc::new(Hub { inputs: Mutex::new(inputs), pages: Mutex::new(vec![]), hello: Mutex::new(None) });
        let shared = hub.clone();
        std::thread::Builder::new()
            .name("console-web".into())
            .spawn(move || {
                for stream in listener.incoming().flatten() {
                    let hub = shared.clone();
                    let _ = std::thread::Builder::new().name("console-page".into()).spawn(move || {
                        let peer = stream.peer_addr().map_or("?".to_string(), |a| a.to_string());
                        if let Err(e) = serve(stream, &hub) {
                            eprintln!("console: connection from {peer}: {e}");
                        }
                    });
                }
            })
            .context("starting the console's web thread")?;
        Ok(Self { address, hub })
    }
}

/// One request's line and headers (names in lower case).
#[derive(Debug)]
pub(super) struct Head {
    pub method: String,
    pub path: String,
    pub headers: HashMap<String, String>,
}

pub(super) fn read_head(stream: &mut impl Read) -> Result<Head> {
    let mut raw = vec![];
    let mut byte = [0u8; 1];
    while !raw.ends_with(b"\r\n\r\n") {
        if raw.len() > MAX_HEAD {
            anyhow::bail!("request head over {MAX_HEAD} bytes");
        }
        if stream.read(&mut byte)? == 0 {
            anyhow::bail!("closed before the request ended");
        }
        raw.push(byte[0]);
    }
    parse_head(&String::from_utf8_lossy(&raw))
}

fn parse_head(text: &str) -> Result<Head> {
    let mut lines = text.split("\r\n");
    let mut first = lines.next().unwrap_or_default().split_whitespace();
    let (Some(method), Some(path)) = (first.next(), first.next()) else { anyhow::bail!("not an HTTP request line: {text:?}") };
    let headers = lines.filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string())).collect();
    Ok(Head { method: method.to_string(), path: path.to_string(), headers })
}

pub(super) fn respond(stream: &mut TcpStream, status: &str, kind: &str, body: &str) -> Result<()> {
    write!(stream, "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n{body}", body.len())?;
    Ok(())
}

/// Only pages served from this console may open a socket: a page from another site in the
/// same browser must not drive the robots.
pub(super) fn same_origin(head: &Head) -> bool {
    let Some(origin) = head.headers.get("origin") else { return true };
    let host = head.headers.get("host").map(String::as_str).unwrap_or_default();
    origin.split_once("://").is_some_and(|(_, rest)| rest.trim_end_matches('/') == host)
}

fn serve(mut stream: TcpStream, hub: &Hub) -> Result<()> {
    let head = read_head(&mut stream)?;
    let path = head.path.split('?').next().unwrap_or_default();
    if head.method != "GET" {
        return respond(&mut stream, "405 Method Not Allowed", "text/plain", "the console serves GET only");
    }
    match path {
        "/" | "/index.html" => respond(&mut stream, "200 OK", "text/html; charset=utf-8", PAGE),
        "/console.js" => respond(&mut stream, "200 OK", "text/javascript; charset=utf-8", SCRIPT),
        "/console.css" => respond(&mut stream, "200 OK", "text/css; charset=utf-8", STYLE),
        "/ws" => {
            let Some(key) = head.headers.get("sec-websocket-key").filter(|_| head.headers.get("upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket"))) else {
                return respond(&mut stream, "400 Bad Request", "text/plain", "/ws is the console's WebSocket");
            };
            if !same_origin(&head) {
                eprintln!("console: refused a socket: its page came from {}", head.headers["origin"]);
                return respond(&mut stream, "403 Forbidden", "text/plain", "the console accepts sockets from its own page only");
            }
            write!(stream, "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {}\r\n\r\n", accept_key(key))?;
            socket(stream, hub)
        }
        _ => respond(&mut stream, "404 Not Found", "text/plain", "not part of the console"),
    }
}

/// A page's socket: a writer thread sends what the hub publishes; this thread reads.
fn socket(stream: TcpStream, hub: &Hub) -> Result<()> {
    // Nothing is shown (and nothing counts as connected) before the simulators are up.
    let hello = loop {
        if let Some(h) = hub.hello.lock().expect("hello").clone() {
            break h;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (out, queue) = channel();
    out.send(Outgoing::Text(hello)).expect("the queue is open");
    let writer = stream.try_clone()?;
    let writing = std::thread::Builder::new().name("console-page-writer".into()).spawn(move || write_loop(writer, queue))?;
    hub.pages.lock().expect("pages").push(out.clone());
    if !hub.input(ConsoleInput::Connected) {
        return Ok(());
    }
    let mut reader = BufReader::new(stream);
    let result = read_loop(&mut reader, hub, &out);
    let _ = out.send(Outgoing::Close);
    let _ = writing.join();
    hub.input(ConsoleInput::Disconnected);
    result
}

fn read_loop(reader: &mut impl Read, hub: &Hub, out: &Sender<Outgoing>) -> Result<()> {
    let mut pong = |payload| {
        let _ = out.send(Outgoing::Pong(payload));
    };
    loop {
        let Some(frame) = read_message(reader, &mut pong)? else { return Ok(()) };
        let refused = match frame {
            Frame::Text(text) => match ClientMessage::parse(&text) {
                Ok(message) => {
                    if !hub.input(ConsoleInput::Message(message)) {
                        return Ok(());
                    }
                    None
                }
                Err(e) => Some(e),
            },
            Frame::Binary => Some(ProtocolError::Binary),
            Frame::Close => return Ok(()),
        };
        if let Some(e) = refused {
            eprintln!("console: refused a message: {e}");
            let _ = out.send(Outgoing::Text(Arc::from(ServerMessage::Error { message: e.to_string() }.to_json())));
        }
    }
}

fn write_loop(mut stream: TcpStream, queue: Receiver<Outgoing>) {
    for message in queue {
        let (opcode, payload): (u8, &[u8]) = match &message {
            Outgoing::Text(t) => (0x1, t.as_bytes()),
            Outgoing::Pong(p) => (0xA, p),
            Outgoing::Close => (0x8, &[]),
        };
        if stream.write_all(&frame(opcode, payload)).is_err() || matches!(message, Outgoing::Close) {
            break;
        }
    }
    let _ = stream.shutdown(std::net::Shutdown::Both);
}

/// One message from the page, fragments joined.
#[derive(Debug, PartialEq)]
enum Frame {
    Text(String),
    Binary,
    Close,
}

/// The next message; `None` at the end of the stream. Pings (which may come between a
/// message's fragments) go to `ping`.
fn read_message(reader: &mut impl Read, ping: &mut impl FnMut(Vec<u8>)) -> Result<Option<Frame>> {
    let mut message: Vec<u8> = vec![];
    let mut kind = None;
    loop {
        let mut head = [0u8; 2];
        match reader.read_exact(&mut head) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let (fin, opcode, masked) = (head[0] & 0x80 != 0, head[0] & 0x0F, head[1] & 0x80 != 0);
        let len = match head[1] & 0x7F {
            126 => {
                let mut b = [0u8; 2];
                reader.read_exact(&mut b)?;
                u16::from_be_bytes(b) as usize
            }
            127 => {
                let mut b = [0u8; 8];
                reader.read_exact(&mut b)?;
                usize::try_from(u64::from_be_bytes(b)).unwrap_or(usize::MAX)
            }
            n => n as usize,
        };
        if !masked {
            anyhow::bail!("a page's frames must be masked (RFC 6455 5.1)");
        }
        if len > MAX_MESSAGE || message.len() + len > MAX_MESSAGE {
            anyhow::bail!("a message over {MAX_MESSAGE} bytes");
        }
        let mut mask = [0u8; 4];
        reader.read_exact(&mut mask)?;
        let mut payload = vec![0u8; len];
        reader.read_exact(&mut payload)?;
        for (k, b) in payload.iter_mut().enumerate() {
            *b ^= mask[k % 4];
        }
        match opcode {
            0x8 => return Ok(Some(Frame::Close)),
            0x9 => {
                ping(payload);
                continue;
            }
            0xA => continue,
            0x1 | 0x2 if kind.is_none() => kind = Some(opcode),
            0x0 if kind.is_some() => {}
            other => anyhow::bail!("unexpected WebSocket opcode {other:#x}"),
        }
        message.extend_from_slice(&payload);
        if fin {
            return Ok(Some(match kind {
                Some(0x1) => Frame::Text(String::from_utf8(message).map_err(|_| anyhow::anyhow!("a text message that is not UTF-8"))?),
                _ => Frame::Binary,
            }));
        }
    }
}

/// A server frame (unmasked, unfragmented).
fn frame(opcode: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![0x80 | opcode];
    match payload.len() {
        n if n < 126 => out.push(n as u8),
        n if n <= u16::MAX as usize => {
            out.push(126);
            out.extend_from_slice(&(n as u16).to_be_bytes());
        }
        n => {
            out.push(127);
            out.extend_from_slice(&(n as u64).to_be_bytes());
        }
    }
    out.extend_from_slice(payload);
    out
}

fn accept_key(key: &str) -> String {
    base64(&sha1(format!("{}{WEBSOCKET_GUID}", key.trim()).as_bytes()))
}

fn base64(bytes: &[u8]) -> String {
    const DIGITS: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (k, &b)| acc | (u32::from(b) << (16 - 8 * k)));
        for k in 0..4 {
            out.push(if k <= chunk.len() { DIGITS[(n >> (18 - 6 * k)) as usize & 63] as char } else { '=' });
        }
    }
    out
}

/// SHA-1 (FIPS 180-4), which the WebSocket handshake prescribes; nothing else uses it.
fn sha1(data: &[u8]) -> [u8; 20] {
    let mut h: [u32; 5] = [0x67452301, 0xEFCDAB89, 0x98BADCFE, 0x10325476, 0xC3D2E1F0];
    let mut message = data.to_vec();
    message.push(0x80);
    while message.len() % 64 != 56 {
        message.push(0);
    }
    message.extend_from_slice(&((data.len() as u64) * 8).to_be_bytes());
    for block in message.chunks(64) {
        let mut w = [0u32; 80];
        for t in 0..16 {
            w[t] = u32::from_be_bytes([block[4 * t], block[4 * t + 1], block[4 * t + 2], block[4 * t + 3]]);
        }
        for t in 16..80 {
            w[t] = (w[t - 3] ^ w[t - 8] ^ w[t - 14] ^ w[t - 16]).rotate_left(1);
        }
        let [mut a, mut b, mut c, mut d, mut e] = h;
        for (t, &wt) in w.iter().enumerate() {
            let (f, k) = match t {
                0..=19 => ((b & c) | (!b & d), 0x5A827999),
                20..=39 => (b ^ c ^ d, 0x6ED9EBA1),
                40..=59 => ((b & c) | (b & d) | (c & d), 0x8F1BBCDC),
                _ => (b ^ c ^ d, 0xCA62C1D6),
            };
            let temp = a.rotate_left(5).wrapping_add(f).wrapping_add(e).wrapping_add(k).wrapping_add(wt);
            (e, d, c, b, a) = (d, c, b.rotate_left(30), a, temp);
        }
        for (x, y) in h.iter_mut().zip([a, b, c, d, e]) {
            *x = x.wrapping_add(y);
        }
    }
    let mut out = [0u8; 20];
    for (k, x) in h.iter().enumerate() {
        out[4 * k..4 * k + 4].copy_from_slice(&x.to_be_bytes());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_handshake_answers_the_rfc_example() {
        let hex: String = sha1(b"abc").iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "a9993e364706816aba3e25717850c26c9cd0d89d");
        assert_eq!(accept_key("dGhlIHNhbXBsZSBub25jZQ=="), "s3pPLMBiTxaQ9kYGzzhZRbK+xOo=");
        assert_eq!(base64(b"ab"), "YWI=");
        assert_eq!(base64(b"a"), "YQ==");
    }

    /// A page's frame: masked, possibly fragmented.
    fn client_frame(opcode: u8, fin: bool, payload: &[u8]) -> Vec<u8> {
        let mask = [7u8, 1, 200, 33];
        let mut f = frame(opcode, payload);
        if !fin {
            f[0] &= 0x7F;
        }
        let at = f.len() - payload.len();
        f[1] |= 0x80;
        let mut out = f[..at].to_vec();
        out.extend_from_slice(&mask);
        out.extend(payload.iter().enumerate().map(|(k, b)| b ^ mask[k % 4]));
        out
    }

    #[test]
    fn frames_are_read_whole_and_bad_ones_refused() {
        let long = "x".repeat(70_000);
        let mut wire = client_frame(0x1, true, br#"{"type":"end_session"}"#);
        wire.extend(client_frame(0x1, false, b"he"));
        wire.extend(client_frame(0x9, true, b"p"));
        wire.extend(client_frame(0x0, true, b"llo"));
        wire.extend(client_frame(0x1, true, long.as_bytes()));
        wire.extend(client_frame(0x2, true, b"\x00"));
        wire.extend(client_frame(0x8, true, b""));
        let mut r = wire.as_slice();
        let mut pings = vec![];
        let mut next = || read_message(&mut r, &mut |p| pings.push(p)).unwrap();
        assert_eq!(next(), Some(Frame::Text(r#"{"type":"end_session"}"#.into())));
        assert_eq!(next(), Some(Frame::Text("hello".into())), "fragments joined around a ping");
        assert_eq!(next(), Some(Frame::Text(long)));
        assert_eq!(next(), Some(Frame::Binary));
        assert_eq!(next(), Some(Frame::Close));
        assert_eq!(next(), None);
        assert_eq!(pings, [b"p".to_vec()]);

        let refused = |wire: Vec<u8>| read_message(&mut wire.as_slice(), &mut |_| {}).unwrap_err().to_string();
        assert!(refused(frame(0x1, b"hi")).contains("masked"));
        assert!(refused(client_frame(0x1, true, &[0xff, 0xfe])).contains("UTF-8"));
        assert!(refused(client_frame(0x0, true, b"x")).contains("opcode"));
    }

    #[test]
    fn sockets_from_other_origins_are_refused() {
        let head = |origin: Option<&str>| {
            let extra = origin.map_or(String::new(), |o| format!("Origin: {o}\r\n"));
            parse_head(&format!("GET /ws HTTP/1.1\r\nHost: 127.0.0.1:8080\r\n{extra}\r\n")).unwrap()
        };
        assert!(same_origin(&head(Some("http://127.0.0.1:8080"))));
        assert!(same_origin(&head(None)), "a non-browser client sends no origin");
        assert!(!same_origin(&head(Some("http://example.test"))));
        assert!(!same_origin(&head(Some("http://127.0.0.1:9999"))));
        assert!(parse_head("garbage").is_err());
    }
}
