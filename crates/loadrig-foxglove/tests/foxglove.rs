//! The Foxglove bridge end to end: a session on the simulated rig (real
//! time, over the pty) mirrored to the bridge; a plain WebSocket client
//! negotiates the protocol, reads the channel list, subscribes to
//! `/telemetry` and counts what arrives against the device's telemetry
//! rate. Both subprotocol names are served; a client offering neither is
//! turned away.

use std::net::TcpStream;
use std::time::{Duration, Instant};

use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

use loadrig_session::{Command, ControlMode, Session, SessionConfig};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

fn connect(
    addr: std::net::SocketAddr,
    subprotocol: Option<&str>,
) -> Result<WebSocket<TcpStream>, String> {
    let mut request = format!("ws://{addr}")
        .into_client_request()
        .map_err(|e| e.to_string())?;
    if let Some(p) = subprotocol {
        request.headers_mut().insert(
            "sec-websocket-protocol",
            p.parse().map_err(|e| format!("{e}"))?,
        );
    }
    let stream = TcpStream::connect(addr).map_err(|e| e.to_string())?;
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| e.to_string())?;
    let (ws, response) = tungstenite::client::client(request, stream).map_err(|e| e.to_string())?;
    let chosen = response
        .headers()
        .get("sec-websocket-protocol")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    if chosen.as_deref() != subprotocol {
        return Err(format!("negotiated {chosen:?}, asked {subprotocol:?}"));
    }
    Ok(ws)
}

fn text(ws: &mut WebSocket<TcpStream>) -> serde_json::Value {
    loop {
        match ws.read().expect("a message") {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON"),
            Message::Binary(_) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
}

#[test]
fn a_client_subscribed_to_telemetry_gets_it_at_the_telemetry_rate() {
    let (mirror, bridge) =
        loadrig_foxglove::start_with_mirror("127.0.0.1:0").expect("the bridge starts");
    let addr = bridge.local_addr();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut config = SessionConfig::new(
        ControlMode::PositionPd,
        GainSets::shipped().expect("shipped gains"),
    );
    config.recording.log_dir = dir.path().to_path_buf();
    config.recording.options.sync_to_disk = false;
    config.recording.options.mirror = Some(mirror);
    let session = Session::start(config).expect("the session starts");
    session
        .request(
            Command::Connect(loadrig_lab::builtin::simulated_port(SimConfig::ht04(), 1)),
            Duration::from_secs(10),
        )
        .expect("connects to the simulated rig");
    let rate_hz = f64::from(
        session
            .snapshot()
            .handshake
            .expect("handshake")
            .capabilities
            .telemetry_rate_hz,
    );

    // The older subprotocol name (PlotJuggler's plugin asks for it).
    let mut ws = connect(addr, Some("foxglove.websocket.v1")).expect("handshake");
    let info = text(&mut ws);
    assert_eq!(info["op"], "serverInfo", "{info}");
    let advertise = text(&mut ws);
    assert_eq!(advertise["op"], "advertise", "{advertise}");
    let channels = advertise["channels"].as_array().expect("channels");
    let find = |topic: &str| {
        channels
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic} advertised: {advertise}"))
    };
    let telemetry = find("/telemetry");
    assert_eq!(telemetry["encoding"], "json");
    assert_eq!(telemetry["schemaName"], "loadrig.TelemetrySample");
    assert_eq!(telemetry["schemaEncoding"], "jsonschema");
    let schema: serde_json::Value =
        serde_json::from_str(telemetry["schema"].as_str().expect("schema text")).expect("schema");
    assert!(schema["properties"]["torque_nm"].is_object(), "{schema}");
    assert_eq!(find("/log")["schemaName"], "foxglove.Log");
    for topic in ["/setpoint", "/arc", "/events", "/link"] {
        find(topic);
    }
    let subscribe = serde_json::json!({
        "op": "subscribe",
        "subscriptions": [{ "id": 7, "channelId": telemetry["id"] }],
    });
    ws.send(Message::text(subscribe.to_string()))
        .expect("subscribe");

    // Count for 2 s after a settling half second.
    let mut count = 0u64;
    let mut last_t_ns = 0u64;
    let mut sample: Option<serde_json::Value> = None;
    let start = Instant::now();
    let counting_from = start + Duration::from_millis(500);
    let until = counting_from + Duration::from_secs(2);
    while Instant::now() < until {
        if let Message::Binary(b) = ws.read().expect("a message") {
            assert!(b.len() > 13, "{} bytes", b.len());
            assert_eq!(b[0], 1, "message data opcode");
            assert_eq!(u32::from_le_bytes([b[1], b[2], b[3], b[4]]), 7);
            let t_ns = u64::from_le_bytes(b[5..13].try_into().expect("8 bytes"));
            assert!(t_ns >= last_t_ns, "timestamps go forward");
            last_t_ns = t_ns;
            if Instant::now() >= counting_from {
                count += 1;
                if sample.is_none() {
                    sample = Some(serde_json::from_slice(&b[13..]).expect("a JSON payload"));
                }
            }
        }
    }
    let per_s = count as f64 / 2.0;
    let sample = sample.expect("telemetry arrived");
    assert!(
        sample["torque_nm"].is_number() && sample["state_code"].is_number(),
        "{sample}"
    );
    assert!(
        per_s > 0.8 * rate_hz && per_s < 1.1 * rate_hz,
        "{per_s:.0} messages/s on /telemetry, the device sends {rate_hz} Hz"
    );
    eprintln!("foxglove: {per_s:.0} /telemetry messages per second (device {rate_hz} Hz)");

    // The SDK's name is served too; a client offering neither is refused.
    let mut sdk = connect(addr, Some("foxglove.sdk.v1")).expect("handshake");
    assert_eq!(text(&mut sdk)["op"], "serverInfo");
    assert!(connect(addr, None).is_err(), "no subprotocol: refused");
    assert!(connect(addr, Some("something.else")).is_err());

    drop(ws);
    drop(sdk);
    session.shutdown().expect("a clean end");
    assert!(bridge.stop().is_some(), "the mirror's end comes back");
}
