//! The Foxglove bridge: the session's channels live over the Foxglove
//! WebSocket protocol, for Foxglove (app and web) and PlotJuggler's
//! Foxglove-bridge plugin.
//!
//! It serves both subprotocol names the protocol has had:
//! `foxglove.sdk.v1` (what the Foxglove SDK 0.30 speaks) and
//! `foxglove.websocket.v1` (what older clients, PlotJuggler's plugin
//! among them, ask for); their v1 messages are the same. The `foxglove`
//! crate serves only the first, so the protocol's JSON-channel subset is
//! written here on tokio: `serverInfo`, `advertise` (every recording
//! channel, with the recordings' JSON Schemas, `/log` as `foxglove.Log`),
//! `subscribe` / `unsubscribe`, and binary message data (opcode 1,
//! subscription id, timestamp in ns, the JSON payload).
//!
//! Data comes from the recorder's [`Mirror`]: the recorder's writer thread
//! hands each record on once it has written it, through a bounded channel.
//! Nothing here runs on the control thread, nor costs it anything; a
//! record is turned into JSON only when some client subscribed to its
//! channel, and a client that falls behind loses messages (counted) instead
//! of slowing anyone.

use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt as _, StreamExt as _};
use loadrig_record::{ChannelKind, LogMessage, Mirror, Record};
use tokio::sync::broadcast;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};
use tokio_tungstenite::tungstenite::http::{HeaderValue, StatusCode};

/// The subprotocol names served, newest first.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Copies of records the mirror holds when the bridge is behind (about 2 s
/// of a 1 kHz session's channels).
pub const MIRROR_CAPACITY: usize = 16_384;

/// Why the bridge could not start.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The listening socket could not be bound or set up.
    #[error(
        "the Foxglove bridge cannot listen on {addr}: {source}; pick another address or port (e.g. 127.0.0.1:8766)"
    )]
    Bind {
        /// The address asked for, as given.
        addr: String,
        /// What the system said (address in use, not available, ...).
        source: std::io::Error,
    },
    /// A thread could not be spawned, or the mirror's receiving end was
    /// already taken by another bridge.
    #[error("the Foxglove bridge could not start its threads: {0}")]
    Thread(std::io::Error),
}

/// Counters of a running bridge.
#[derive(Debug, Default)]
pub struct BridgeStats {
    /// Clients connected now (past the WebSocket handshake).
    pub clients: AtomicUsize,
    /// Message-data frames sent to clients.
    pub messages_sent: AtomicU64,
    /// Messages a lagging client missed.
    pub messages_lagged: AtomicU64,
    /// Clients turned away (no Foxglove subprotocol offered).
    pub refused: AtomicU64,
}

/// What the feed thread hands the connections: a channel index, its
/// timestamp and JSON payload.
#[derive(Debug, Clone)]
struct Outgoing {
    channel: usize,
    t_ns: u64,
    payload: Arc<[u8]>,
}

/// A running bridge. [`Bridge::stop`] (or dropping it) ends it and gives
/// the mirror's receiving end back.
pub struct Bridge {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<JoinHandle<()>>,
    feed: Option<JoinHandle<Receiver<Record>>>,
    stats: Arc<BridgeStats>,
}

/// Per channel: how many subscriptions all clients hold.
type Subscribed = Arc<Vec<AtomicUsize>>;

impl Bridge {
    /// Listen on `addr` (e.g. "127.0.0.1:8765"; port 0 picks one) and
    /// serve what `records` brings (the receiving end of a [`Mirror`]),
    /// taken out of the option only once listening works (so that a busy
    /// port leaves it for the next try).
    pub fn start(
        addr: &str,
        records: &mut Option<Receiver<Record>>,
    ) -> Result<Bridge, BridgeError> {
        let listener = std::net::TcpListener::bind(addr).map_err(|source| BridgeError::Bind {
            addr: addr.to_string(),
            source,
        })?;
        let local = listener.local_addr().map_err(|source| BridgeError::Bind {
            addr: addr.to_string(),
            source,
        })?;
        listener
            .set_nonblocking(true)
            .map_err(|source| BridgeError::Bind {
                addr: addr.to_string(),
                source,
            })?;
        let records = records.take().ok_or_else(|| {
            BridgeError::Thread(std::io::Error::other(
                "the mirror's receiving end is already in use by another bridge",
            ))
        })?;
        let stats = Arc::new(BridgeStats::default());
        let subscribed: Subscribed = Arc::new(
            (0..ChannelKind::ALL.len())
                .map(|_| AtomicUsize::new(0))
                .collect(),
        );
        let (tx, _) = broadcast::channel::<Outgoing>(8192);
        let stop = Arc::new(AtomicBool::new(false));

        let feed = {
            let (tx, subscribed, stop) = (tx.clone(), subscribed.clone(), stop.clone());
            std::thread::Builder::new()
                .name("loadrig-foxglove-feed".into())
                .spawn(move || feed(records, &tx, &subscribed, &stop))
                .map_err(BridgeError::Thread)?
        };
        let (shutdown, shutdown_rx) = tokio::sync::oneshot::channel();
        let server = {
            let stats = stats.clone();
            std::thread::Builder::new()
                .name("loadrig-foxglove".into())
                .spawn(move || {
                    let runtime = match tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()
                    {
                        Ok(r) => r,
                        Err(e) => {
                            tracing::error!("the Foxglove bridge could not start tokio: {e}");
                            return;
                        }
                    };
                    runtime.block_on(serve(listener, tx, subscribed, stats, shutdown_rx));
                })
                .map_err(BridgeError::Thread)?
        };
        tracing::info!("Foxglove bridge on ws://{local}");
        Ok(Bridge {
            addr: local,
            stop,
            shutdown: Some(shutdown),
            server: Some(server),
            feed: Some(feed),
            stats,
        })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its counters, updated live while it runs.
    pub fn stats(&self) -> &BridgeStats {
        &self.stats
    }

    /// Stop serving; the mirror's receiving end, to start again later.
    pub fn stop(mut self) -> Option<Receiver<Record>> {
        self.halt()
    }

    fn halt(&mut self) -> Option<Receiver<Record>> {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(s) = self.shutdown.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.server.take() {
            let _ = t.join();
        }
        self.feed.take().and_then(|t| t.join().ok())
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.halt();
    }
}

/// A mirror switched on and a bridge serving it: what `loadrig run
/// --foxglove` and the window's switch use.
pub fn start_with_mirror(addr: &str) -> Result<(Mirror, Bridge), BridgeError> {
    let (mirror, rx) = Mirror::new(MIRROR_CAPACITY);
    let bridge = Bridge::start(addr, &mut Some(rx))?;
    mirror.set_enabled(true);
    Ok((mirror, bridge))
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// The feed thread: records in, JSON out for the channels someone
/// subscribed to. Timestamps are the session's time on the wall clock of
/// the first record (so the session's own spacing is kept).
fn feed(
    records: Receiver<Record>,
    tx: &broadcast::Sender<Outgoing>,
    subscribed: &Subscribed,
    stop: &AtomicBool,
) -> Receiver<Record> {
    let mut epoch_ns: Option<i128> = None;
    let log = ChannelKind::Log.index();
    while !stop.load(Ordering::Relaxed) {
        let record = match records.recv_timeout(Duration::from_millis(50)) {
            Ok(r) => r,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let channel = record.channel().index();
        let wanted = subscribed[channel].load(Ordering::Relaxed) > 0;
        let event =
            matches!(record, Record::Event(_)) && subscribed[log].load(Ordering::Relaxed) > 0;
        if !wanted && !event {
            continue;
        }
        let t_ns_rel = (record.t_s() * 1e9) as i128;
        let epoch = *epoch_ns.get_or_insert(i128::from(now_ns()) - t_ns_rel);
        let t_ns = u64::try_from(epoch + t_ns_rel).unwrap_or(0);
        if wanted {
            let mut payload = Vec::with_capacity(256);
            if record.write_json(&mut payload).is_ok() {
                let _ = tx.send(Outgoing {
                    channel,
                    t_ns,
                    payload: payload.into(),
                });
            }
        }
        if let (true, Record::Event(e)) = (event, &record)
            && let Ok(payload) = serde_json::to_vec(&LogMessage::of_event(e, t_ns))
        {
            let _ = tx.send(Outgoing {
                channel: log,
                t_ns,
                payload: payload.into(),
            });
        }
    }
    records
}

/// Channel id on the wire of a channel (its index + 1).
fn wire_id(channel: usize) -> u64 {
    channel as u64 + 1
}

fn advertise() -> String {
    let channels: Vec<serde_json::Value> = ChannelKind::ALL
        .iter()
        .map(|c| {
            serde_json::json!({
                "id": wire_id(c.index()),
                "topic": c.topic(),
                "encoding": "json",
                "schemaName": c.schema_name(),
                "schema": c.json_schema().to_string(),
                "schemaEncoding": "jsonschema",
            })
        })
        .collect();
    serde_json::json!({ "op": "advertise", "channels": channels }).to_string()
}

async fn serve(
    listener: std::net::TcpListener,
    tx: broadcast::Sender<Outgoing>,
    subscribed: Subscribed,
    stats: Arc<BridgeStats>,
    mut shutdown: tokio::sync::oneshot::Receiver<()>,
) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            tracing::error!("the Foxglove bridge cannot listen: {e}");
            return;
        }
    };
    loop {
        tokio::select! {
            _ = &mut shutdown => return,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let (rx, subscribed, stats) = (tx.subscribe(), subscribed.clone(), stats.clone());
                    tokio::spawn(async move {
                        if let Err(e) = client(stream, rx, &subscribed, &stats).await {
                            tracing::info!("Foxglove client {peer}: {e}");
                        }
                    });
                }
                Err(e) => tracing::warn!("the Foxglove bridge could not accept a client: {e}"),
            },
        }
    }
}

/// Pick a subprotocol the client offers, or turn it away.
#[allow(clippy::result_large_err)]
fn negotiate(request: &Request, mut response: Response) -> Result<Response, ErrorResponse> {
    let offered: Vec<String> = request
        .headers()
        .get_all("sec-websocket-protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(',').map(|s| s.trim().to_string()))
        .collect();
    let Some(chosen) = SUBPROTOCOLS
        .iter()
        .find(|p| offered.iter().any(|o| o == *p))
    else {
        let mut refused = ErrorResponse::new(Some(format!(
            "offer one of the Foxglove WebSocket subprotocols {SUBPROTOCOLS:?} (offered: {offered:?})"
        )));
        *refused.status_mut() = StatusCode::BAD_REQUEST;
        return Err(refused);
    };
    response
        .headers_mut()
        .insert("sec-websocket-protocol", HeaderValue::from_static(chosen));
    Ok(response)
}

async fn client(
    stream: tokio::net::TcpStream,
    mut rx: broadcast::Receiver<Outgoing>,
    subscribed: &Subscribed,
    stats: &BridgeStats,
) -> Result<(), String> {
    let _ = stream.set_nodelay(true);
    let mut ws = match tokio_tungstenite::accept_hdr_async(stream, negotiate).await {
        Ok(ws) => ws,
        Err(e) => {
            stats.refused.fetch_add(1, Ordering::Relaxed);
            return Err(format!("handshake refused: {e}"));
        }
    };
    stats.clients.fetch_add(1, Ordering::Relaxed);
    // Subscription id -> channel index, this client's.
    let mut subs: HashMap<u32, usize> = HashMap::new();
    let result = async {
        let info = serde_json::json!({
            "op": "serverInfo",
            "name": format!("loadrig {}", env!("CARGO_PKG_VERSION")),
            "capabilities": [],
            "supportedEncodings": [],
            "metadata": {},
            "sessionId": format!("{}", now_ns()),
        });
        ws.send(Message::text(info.to_string()))
            .await
            .map_err(|e| e.to_string())?;
        ws.send(Message::text(advertise()))
            .await
            .map_err(|e| e.to_string())?;
        loop {
            tokio::select! {
                incoming = ws.next() => match incoming {
                    None => return Ok(()),
                    Some(Err(e)) => return Err(e.to_string()),
                    Some(Ok(Message::Text(text))) => handle_op(text.as_str(), &mut subs, subscribed),
                    Some(Ok(Message::Close(_))) => return Ok(()),
                    Some(Ok(_)) => {}
                },
                out = rx.recv() => match out {
                    Ok(m) => {
                        for (&id, _) in subs.iter().filter(|(_, c)| **c == m.channel) {
                            let mut frame = Vec::with_capacity(13 + m.payload.len());
                            frame.push(1u8);
                            frame.extend_from_slice(&id.to_le_bytes());
                            frame.extend_from_slice(&m.t_ns.to_le_bytes());
                            frame.extend_from_slice(&m.payload);
                            ws.send(Message::binary(frame)).await.map_err(|e| e.to_string())?;
                            stats.messages_sent.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        stats.messages_lagged.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(broadcast::error::RecvError::Closed) => return Ok(()),
                },
            }
        }
    }
    .await;
    for c in subs.values() {
        subscribed[*c].fetch_sub(1, Ordering::Relaxed);
    }
    stats.clients.fetch_sub(1, Ordering::Relaxed);
    result
}

/// A client's `subscribe` / `unsubscribe`; anything else is ignored.
fn handle_op(text: &str, subs: &mut HashMap<u32, usize>, subscribed: &Subscribed) {
    let Ok(v) = serde_json::from_str::<serde_json::Value>(text) else {
        return;
    };
    match v["op"].as_str() {
        Some("subscribe") => {
            for s in v["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(channel)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    continue;
                };
                let Some(index) = (channel as usize)
                    .checked_sub(1)
                    .filter(|&i| i < ChannelKind::ALL.len())
                else {
                    continue;
                };
                let Ok(id) = u32::try_from(id) else { continue };
                if let Some(old) = subs.insert(id, index) {
                    subscribed[old].fetch_sub(1, Ordering::Relaxed);
                }
                subscribed[index].fetch_add(1, Ordering::Relaxed);
            }
        }
        Some("unsubscribe") => {
            for id in v["subscriptionIds"].as_array().into_iter().flatten() {
                if let Some(index) = id
                    .as_u64()
                    .and_then(|i| u32::try_from(i).ok())
                    .and_then(|i| subs.remove(&i))
                {
                    subscribed[index].fetch_sub(1, Ordering::Relaxed);
                }
            }
        }
        _ => {}
    }
}

/// The README's examples, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
