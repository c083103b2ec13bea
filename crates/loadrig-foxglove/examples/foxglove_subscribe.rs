//! A Foxglove WebSocket client that subscribes to every channel a bridge
//! advertises and prints the messages per second per topic: to see what
//! `loadrig run --foxglove` serves without Foxglove, and to load the bridge
//! while measuring its cost to the control loop.
//!
//!     cargo run --release -p loadrig-foxglove --example foxglove_subscribe -- 127.0.0.1:8765 [seconds]

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let addr = args.next().unwrap_or_else(|| "127.0.0.1:8765".into());
    let seconds: f64 = match args.next() {
        Some(s) => s.parse()?,
        None => f64::INFINITY,
    };
    // The bridge may still be starting: try for a few seconds.
    let started = Instant::now();
    let stream = loop {
        match TcpStream::connect(&addr) {
            Ok(s) => break s,
            Err(e) if started.elapsed() < Duration::from_secs(10) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => anyhow::bail!("cannot reach the bridge at {addr}: {e}"),
        }
    };
    let mut request = format!("ws://{addr}").into_client_request()?;
    request
        .headers_mut()
        .insert("sec-websocket-protocol", "foxglove.websocket.v1".parse()?);
    let (mut ws, _) = tungstenite::client::client(request, stream)?;
    let mut topics: BTreeMap<u64, String> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let t0 = Instant::now();
    let mut last_print = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        match ws.read()? {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(t.as_str())?;
                if v["op"] == "advertise" {
                    let mut subs = Vec::new();
                    for c in v["channels"].as_array().into_iter().flatten() {
                        if let (Some(id), Some(topic)) = (c["id"].as_u64(), c["topic"].as_str()) {
                            topics.insert(id, topic.to_string());
                            subs.push(serde_json::json!({ "id": id, "channelId": id }));
                        }
                    }
                    let sub = serde_json::json!({ "op": "subscribe", "subscriptions": subs });
                    ws.send(Message::text(sub.to_string()))?;
                }
            }
            Message::Binary(b) if b.len() >= 13 && b[0] == 1 => {
                let id = u64::from(u32::from_le_bytes([b[1], b[2], b[3], b[4]]));
                let topic = topics.get(&id).cloned().unwrap_or_else(|| format!("#{id}"));
                *counts.entry(topic).or_default() += 1;
            }
            Message::Close(_) => break,
            _ => {}
        }
        if last_print.elapsed() >= Duration::from_secs(1) {
            let s = last_print.elapsed().as_secs_f64();
            let line: Vec<String> = counts
                .iter()
                .map(|(t, n)| format!("{t} {:.0}/s", *n as f64 / s))
                .collect();
            println!("{}", line.join(", "));
            counts.clear();
            last_print = Instant::now();
        }
    }
    Ok(())
}
