//! The console's web server: the page (HTML, CSS, JavaScript compiled into the binary) and one
//! WebSocket per open page, served by axum on a tokio runtime of its own in the background. A
//! socket's text messages are parsed into the console protocol and handed to the operator; the
//! operator's state and replies go out to every open page. A message that does not parse is
//! answered with an error on that socket and logged.
//!
//! Every request passes [`Access`] first: a Host the console does not answer to is refused
//! (a DNS-rebinding page carries its own name in both Host and Origin, so an Origin check alone
//! does not stop it), a page from another origin may not open a socket or save thresholds, and
//! a console served beyond this machine asks for its session token.

use std::net::{IpAddr, SocketAddr};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{Context, Result};
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use pato_core::fleet::ConsoleInput;
use pato_core::fleet::console_protocol::{ClientMessage, ProtocolError, ServerMessage};
use tokio::sync::mpsc::{UnboundedSender, unbounded_channel};

const PAGE: &str = include_str!("page/index.html");
const SCRIPT: &str = include_str!("page/console.js");
pub(super) const STYLE: &str = include_str!("page/console.css");

/// Messages beyond this close the socket (a page's messages are a few dozen bytes).
const MAX_MESSAGE: usize = 1 << 16;
/// A page that sends nothing for this long is silent: the robot it drives stops at once (dead
/// man). The page pings every 0.5 s, so this allows two lost pings and a slow tick.
pub const HEARTBEAT: Duration = Duration::from_millis(1500);
/// The name of the cookie that carries the session token after the first page load.
const TOKEN_COOKIE: &str = "pato_token";

/// Who may use a server: the Host names it answers to, and the session's token when it is
/// served beyond this machine.
#[derive(Debug, Clone)]
pub struct Access {
    hosts: Vec<String>,
    /// Bound to every address (0.0.0.0, [::]): any IP literal is this machine's, as the person
    /// typed it. A rebinding page always comes by a name, never by an address.
    any_address: bool,
    port: u16,
    pub token: Option<String>,
}

impl Access {
    /// For a server bound to `bind` on `port`: localhost, 127.0.0.1 and [::1], and the bound
    /// address itself (every address of this machine for 0.0.0.0 or [::]); a token unless the
    /// address is loopback.
    pub fn new(bind: IpAddr, port: u16) -> Self {
        let mut hosts = vec!["localhost".to_string(), "127.0.0.1".into(), "[::1]".into()];
        if !bind.is_unspecified() && !bind.is_loopback() {
            hosts.push(match bind {
                IpAddr::V4(a) => a.to_string(),
                IpAddr::V6(a) => format!("[{a}]"),
            });
        }
        let token = (!bind.is_loopback()).then(|| {
            let bytes: [u8; 16] = rand::random();
            bytes.iter().map(|b| format!("{b:02x}")).collect()
        });
        Self { hosts, any_address: bind.is_unspecified(), port, token }
    }

    /// The address a person opens: the token in it where one is needed.
    pub fn url(&self, host: &str) -> String {
        match &self.token {
            Some(t) => format!("http://{host}:{}/?token={t}", self.port),
            None => format!("http://{host}:{}/", self.port),
        }
    }

    /// Why `headers` (and the request's `query`) may not be served, if they may not.
    fn refusal(&self, headers: &HeaderMap, query: Option<&str>) -> Option<&'static str> {
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or_default();
        let (name, port) = split_host(host);
        let literal = name.parse::<std::net::Ipv4Addr>().is_ok() || name.strip_prefix('[').and_then(|n| n.strip_suffix(']')).is_some_and(|n| n.parse::<std::net::Ipv6Addr>().is_ok());
        let known = self.hosts.iter().any(|h| h.eq_ignore_ascii_case(name)) || (self.any_address && literal);
        if !known || port.is_some_and(|p| p != self.port) {
            return Some("this console answers to localhost, 127.0.0.1, [::1] and the address it was bound to only");
        }
        if let Some(token) = &self.token {
            let in_query = query.is_some_and(|q| q.split('&').any(|kv| kv.strip_prefix("token=") == Some(token.as_str())));
            let in_cookie = headers.get_all(header::COOKIE).iter().filter_map(|c| c.to_str().ok()).flat_map(|c| c.split(';')).any(|kv| kv.trim().strip_prefix(TOKEN_COOKIE).and_then(|v| v.strip_prefix('=')) == Some(token.as_str()));
            if !in_query && !in_cookie {
                return Some("this console is served beyond this machine: open the address it printed, with its token");
            }
        }
        None
    }
}

/// `name` and port of a Host header (`[::1]:8080`, `localhost`).
fn split_host(host: &str) -> (&str, Option<u16>) {
    let (name, port) = match host.rsplit_once(':') {
        Some((n, p)) if !p.contains(']') => (n, p.parse().ok()),
        _ => (host, None),
    };
    (name, port)
}

/// A request whose Origin (when a browser sends one) is another site than the Host it asked.
pub(super) fn cross_origin(headers: &HeaderMap) -> bool {
    let Some(origin) = headers.get(header::ORIGIN).and_then(|o| o.to_str().ok()) else { return false };
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or_default();
    origin.split_once("://").is_none_or(|(_, rest)| rest.trim_end_matches('/') != host)
}

/// The access check in front of every route; a page load with the token sets its cookie.
pub(super) async fn guard(State(access): State<Arc<Access>>, request: Request, next: Next) -> Response {
    if let Some(why) = access.refusal(request.headers(), request.uri().query()) {
        eprintln!("console: refused a request for {}: {why}", request.uri().path());
        return (StatusCode::FORBIDDEN, why).into_response();
    }
    let mut response = next.run(request).await;
    if let Some(token) = &access.token
        && let Ok(cookie) = HeaderValue::from_str(&format!("{TOKEN_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/"))
    {
        response.headers_mut().insert(header::SET_COOKIE, cookie);
    }
    response
}

/// A static asset, never cached (the binary may change between sessions).
pub(super) fn asset(kind: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, kind), (header::CACHE_CONTROL, "no-store")], body).into_response()
}

/// Serves `app` on `listener` on a runtime of its own, in a background thread.
pub(super) fn serve_in_background(listener: std::net::TcpListener, app: axum::Router, name: &'static str) -> Result<()> {
    listener.set_nonblocking(true)?;
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).thread_name(format!("{name}-web")).enable_all().build().context("starting the web server's runtime")?;
    std::thread::Builder::new().name(format!("{name}-web")).spawn(move || {
        runtime.block_on(async move {
            match tokio::net::TcpListener::from_std(listener) {
                Ok(listener) => {
                    if let Err(e) = axum::serve(listener, app).await {
                        eprintln!("{name}: the web server stopped: {e}");
                    }
                }
                Err(e) => eprintln!("{name}: the web server could not start: {e}"),
            }
        })
    })?;
    Ok(())
}

/// What the connections share.
pub struct Hub {
    inputs: Mutex<Sender<ConsoleInput>>,
    next_page: std::sync::atomic::AtomicU64,
    pages: Mutex<Vec<UnboundedSender<Arc<str>>>>,
    hello: Mutex<Option<Arc<str>>>,
}

impl Hub {
    /// Sends `json` to every open page.
    pub fn publish(&self, json: Arc<str>) {
        self.pages.lock().expect("pages").retain(|p| p.send(json.clone()).is_ok());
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
    pub access: Arc<Access>,
}

impl Server {
    /// Binds `address` (port 0: any free port) and serves in the background.
    pub fn start(address: SocketAddr, inputs: Sender<ConsoleInput>) -> Result<Self> {
        let listener = std::net::TcpListener::bind(address).with_context(|| format!("binding the console to {address} (is the port in use? choose another with --port)"))?;
        let address = listener.local_addr().context("reading the console's address")?;
        let hub = Arc::new(Hub { inputs: Mutex::new(inputs), next_page: 1.into(), pages: Mutex::new(vec![]), hello: Mutex::new(None) });
        let access = Arc::new(Access::new(address.ip(), address.port()));
        let app = axum::Router::new()
            .route("/", axum::routing::get(|| async { asset("text/html; charset=utf-8", PAGE) }))
            .route("/index.html", axum::routing::get(|| async { asset("text/html; charset=utf-8", PAGE) }))
            .route("/console.js", axum::routing::get(|| async { asset("text/javascript; charset=utf-8", SCRIPT) }))
            .route("/console.css", axum::routing::get(|| async { asset("text/css; charset=utf-8", STYLE) }))
            .route("/ws", axum::routing::get(socket).with_state(hub.clone()))
            .fallback(|| async { (StatusCode::NOT_FOUND, "not part of the console") })
            .layer(axum::middleware::from_fn_with_state(access.clone(), guard));
        serve_in_background(listener, app, "console")?;
        Ok(Self { address, hub, access })
    }
}

async fn socket(State(hub): State<Arc<Hub>>, headers: HeaderMap, upgrade: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>) -> Response {
    let Ok(upgrade) = upgrade else { return (StatusCode::BAD_REQUEST, "/ws is the console's WebSocket").into_response() };
    if cross_origin(&headers) {
        eprintln!("console: refused a socket: its page came from {:?}", headers.get(header::ORIGIN));
        return (StatusCode::FORBIDDEN, "the console accepts sockets from its own page only").into_response();
    }
    upgrade.max_message_size(MAX_MESSAGE).on_upgrade(move |socket| page(socket, hub)).into_response()
}

/// One page's socket: a task sends what the hub publishes; this one reads.
async fn page(socket: WebSocket, hub: Arc<Hub>) {
    // Nothing is shown (and nothing counts as connected) before the simulators are up.
    let hello = loop {
        if let Some(h) = hub.hello.lock().expect("hello").clone() {
            break h;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    let page = hub.next_page.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let (mut sink, mut stream) = socket.split();
    let (out, mut queue) = unbounded_channel::<Arc<str>>();
    let _ = out.send(Arc::from(ServerMessage::Welcome { page, heartbeat_seconds: HEARTBEAT.as_secs_f64() }.to_json()));
    let _ = out.send(hello);
    hub.pages.lock().expect("pages").push(out.clone());
    if !hub.input(ConsoleInput::Connected { page }) {
        return;
    }
    let writer = tokio::spawn(async move {
        while let Some(text) = queue.recv().await {
            if sink.send(Message::Text(text.as_ref().into())).await.is_err() {
                break;
            }
        }
        let _ = sink.close().await;
    });
    let mut silent = false;
    loop {
        let message = match tokio::time::timeout(HEARTBEAT, stream.next()).await {
            Ok(Some(m)) => m,
            Ok(None) => break,
            Err(_) => {
                if !silent {
                    silent = true;
                    eprintln!("console: page {page} silent for {:.1} s: the robot it drives stops", HEARTBEAT.as_secs_f64());
                    hub.input(ConsoleInput::Silent { page });
                }
                continue;
            }
        };
        silent = false;
        let refused = match message {
            Ok(Message::Text(text)) => match ClientMessage::parse(&text) {
                Ok(message) => {
                    if !hub.input(ConsoleInput::Message { page, message }) {
                        break;
                    }
                    None
                }
                Err(e) => Some(e),
            },
            Ok(Message::Binary(_)) => Some(ProtocolError::Binary),
            Ok(Message::Close(_)) | Err(_) => break,
            Ok(Message::Ping(_) | Message::Pong(_)) => None,
        };
        if let Some(e) = refused {
            eprintln!("console: refused a message: {e}");
            let _ = out.send(Arc::from(ServerMessage::Error { message: e.to_string() }.to_json()));
        }
    }
    drop(out);
    writer.abort();
    hub.input(ConsoleInput::Disconnected { page });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(header::HeaderName, &str)]) -> HeaderMap {
        pairs.iter().map(|(k, v)| (k.clone(), HeaderValue::from_str(v).unwrap())).collect()
    }

    #[test]
    fn a_rebinding_host_is_refused_and_a_console_beyond_this_machine_asks_for_its_token() {
        let local = Access::new("127.0.0.1".parse().unwrap(), 8080);
        assert_eq!(local.token, None, "loopback: no token");
        for ok in ["127.0.0.1:8080", "localhost:8080", "[::1]:8080", "LOCALHOST:8080", "localhost"] {
            assert_eq!(local.refusal(&headers(&[(header::HOST, ok)]), None), None, "{ok}");
        }
        for bad in ["evil.example:8080", "127.0.0.1.evil.example:8080", "127.0.0.1:9090", ""] {
            assert!(local.refusal(&headers(&[(header::HOST, bad)]), None).is_some(), "{bad}");
        }
        let lan = Access::new("192.168.1.20".parse().unwrap(), 8080);
        let token = lan.token.clone().expect("served beyond loopback: a token");
        assert_eq!(token.len(), 32);
        let host = (header::HOST, "192.168.1.20:8080");
        assert!(lan.refusal(&headers(&[host.clone()]), None).is_some(), "no token");
        assert!(lan.refusal(&headers(&[host.clone()]), Some("token=wrong")).is_some());
        assert_eq!(lan.refusal(&headers(&[host.clone()]), Some(&format!("a=1&token={token}"))), None);
        assert_eq!(lan.refusal(&headers(&[host.clone(), (header::COOKIE, &format!("x=1; {TOKEN_COOKIE}={token}"))]), None), None);
        assert!(lan.url("192.168.1.20").ends_with(&format!("/?token={token}")));
        let any = Access::new("0.0.0.0".parse().unwrap(), 8080);
        let token = any.token.clone().expect("a token");
        assert_eq!(any.refusal(&headers(&[(header::HOST, "10.0.0.5:8080")]), Some(&format!("token={token}"))), None, "bound to every address: any of this machine's addresses");
        assert!(any.refusal(&headers(&[(header::HOST, "rebind.example:8080")]), Some(&format!("token={token}"))).is_some(), "but no name beyond localhost");
    }

    #[test]
    fn another_origin_is_cross_origin() {
        assert!(!cross_origin(&headers(&[(header::HOST, "127.0.0.1:8080")])), "no Origin: not a browser page");
        assert!(!cross_origin(&headers(&[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, "http://127.0.0.1:8080")])));
        assert!(cross_origin(&headers(&[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, "http://evil.example")])));
        assert!(cross_origin(&headers(&[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, "null")])));
    }
}
