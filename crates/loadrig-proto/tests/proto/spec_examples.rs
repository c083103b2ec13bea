//! The generated parts of `docs/protocol.md`: message layouts, frame
//! sizes, example frames. They are rendered from the code; this test fails
//! when the document differs, and rewrites it with
//!
//!     LOADRIG_BLESS=1 cargo test -p loadrig-proto --features std --test proto spec_examples
//!
//! Every example is checked while it is rendered: the annotated bytes are
//! re-derived from the postcard rules the spec states, the frame is rebuilt
//! with the COBS rule the spec states, and the frame decodes.

use crate::common;

use std::fmt::{Debug, Write as _};
use std::path::PathBuf;

use common::layout::{self, hex};
use common::*;
use loadrig_proto::{
    CRC, CRC_LEN, DEFAULT_TELEMETRY_RATE_HZ, DeviceMsg, FirmwareVersion, HandshakeReply, HostFrame,
    HostMsg, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, PROTOCOL_VERSION, RejectReason, SetPoint, WireMessage,
};

fn doc_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../docs/protocol.md")
}

const BLESS: &str =
    "LOADRIG_BLESS=1 cargo test -p loadrig-proto --features std --test proto spec_examples";

/// The COBS rule exactly as the spec states it, for frames below 254
/// bytes: cut the bytes at every 0x00 (dropping it), and write each piece
/// as (its length + 1) followed by the piece.
fn cobs_blocks(raw: &[u8]) -> Vec<Vec<u8>> {
    raw.split(|&b| b == 0)
        .map(|piece| {
            assert!(
                piece.len() < 254,
                "spec rule only covers pieces below 254 bytes"
            );
            let mut block = vec![piece.len() as u8 + 1];
            block.extend_from_slice(piece);
            block
        })
        .collect()
}

fn wire_lines(bytes: &[u8]) -> String {
    bytes.chunks(16).map(hex).collect::<Vec<_>>().join("\n")
}

fn render_example<M: WireMessage + Debug>(out: &mut String, title: &str, note: &str, msg: &M) {
    let payload = payload(msg);
    let crc = CRC.checksum(&payload);
    let mut raw = payload.clone();
    raw.extend_from_slice(&crc.to_le_bytes());
    let blocks = cobs_blocks(&raw);
    let wire = frame(msg);
    let mut rebuilt: Vec<u8> = blocks.concat();
    rebuilt.push(0);
    assert_eq!(
        rebuilt, wire,
        "{title}: the spec's COBS rule disagrees with the code"
    );
    let (got, _) = decode_all::<M>(&wire);
    assert!(
        matches!(&got[..], [Ok(m)] if same_bits(m, msg)),
        "{title}: does not decode: {got:?}"
    );
    let items = layout::annotate(&layout::trace(msg), &payload);

    writeln!(out, "### {title}\n").unwrap();
    if !note.is_empty() {
        writeln!(out, "{note}\n").unwrap();
    }
    writeln!(out, "```rust\n{msg:#?}\n```\n").unwrap();
    writeln!(out, "| payload bytes | field | encoded as | value |").unwrap();
    writeln!(out, "|---|---|---|---|").unwrap();
    for it in &items {
        writeln!(
            out,
            "| `{}` | `{}` | {} | {} |",
            hex(&it.bytes),
            it.path,
            it.what,
            it.value
        )
        .unwrap();
    }
    writeln!(out).unwrap();
    writeln!(
        out,
        "- Payload, {} bytes: `{}`",
        payload.len(),
        hex(&payload)
    )
    .unwrap();
    writeln!(
        out,
        "- CRC-32/ISO-HDLC of the payload: `0x{crc:08X}`, appended LSB first: `{}`",
        hex(&crc.to_le_bytes())
    )
    .unwrap();
    writeln!(
        out,
        "- COBS blocks (one per piece between zeros of payload ‖ CRC): {}",
        blocks
            .iter()
            .map(|b| format!("`{}`", hex(b)))
            .collect::<Vec<_>>()
            .join(" · ")
    )
    .unwrap();
    writeln!(
        out,
        "- On the wire, {} bytes, delimiter included:\n\n```text\n{}\n```\n",
        wire.len(),
        wire_lines(&wire)
    )
    .unwrap();
}

fn examples() -> String {
    let mut out = String::new();
    render_example(
        &mut out,
        "Handshake request (host → device)",
        "The first frame a host sends.",
        &HostFrame {
            seq: 1,
            msg: HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        },
    );
    render_example(
        &mut out,
        "Handshake reply (device → host)",
        "",
        &DeviceMsg::HelloReply(HandshakeReply {
            protocol_version: PROTOCOL_VERSION,
            firmware: FirmwareVersion {
                major: 0,
                minor: 3,
                patch: 1,
            },
            device_id: 0x00C0_FFEE,
            capabilities: capabilities_example(),
            board: board_health_example(),
        }),
    );
    render_example(
        &mut out,
        "Position set point (host → device)",
        "100° (1.7453293 rad) with zero velocity and acceleration feed-forward.",
        &HostFrame {
            seq: 42,
            msg: HostMsg::SetPoint(SetPoint::Position {
                angle_rad: 1.745_329_3,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }),
        },
    );
    render_example(
        &mut out,
        "Telemetry (device → host)",
        "About 12.5 minutes after power-up, enabled in position mode, no fault.",
        &DeviceMsg::Telemetry(telemetry_example()),
    );
    render_example(
        &mut out,
        "Heartbeat (host → device)",
        "",
        &HostFrame {
            seq: 43,
            msg: HostMsg::Heartbeat {
                host_time_us: 1_234_567_890,
            },
        },
    );
    render_example(
        &mut out,
        "Heartbeat echo (device → host)",
        "The answer to the heartbeat above.",
        &DeviceMsg::HeartbeatEcho {
            seq: 43,
            host_time_us: 1_234_567_890,
        },
    );
    render_example(
        &mut out,
        "Acknowledgement (device → host)",
        "For example of an `Enable` sent in host frame 44.",
        &DeviceMsg::Ack { seq: 44 },
    );
    render_example(
        &mut out,
        "Rejection (device → host)",
        "A set point of the wrong drive mode in host frame 45.",
        &DeviceMsg::Reject {
            seq: 45,
            reason: RejectReason::WrongMode,
        },
    );
    out
}

fn sizes() -> String {
    let reg = protocol_registry();
    let overhead = CRC_LEN + 2; // CRC, COBS code byte, delimiter
    let variants = |name: &str| match reg.get(name) {
        Some(layout::TypeDef::Enum(v)) => v.clone(),
        other => panic!("{name}: {other:?}"),
    };
    let (seq_lo, seq_hi) = layout::prim_size("u32").unwrap();
    let mut out = String::new();
    writeln!(
        out,
        "Frame = payload + {CRC_LEN} CRC bytes + 1 COBS overhead byte + 1 delimiter \
         (COBS adds exactly one byte below 254 bytes). Limits: payload ≤ {MAX_PAYLOAD_LEN} bytes, \
         frame ≤ {MAX_FRAME_LEN} bytes.\n"
    )
    .unwrap();
    writeln!(out, "| message | payload bytes | frame bytes on the wire |").unwrap();
    writeln!(out, "|---|--:|--:|").unwrap();
    let mut set_point_max = 0;
    let mut heartbeat = (0, 0);
    for (index, (name, v)) in variants("HostMsg") {
        let (lo, hi) = reg.variant_size(index, &v);
        let (lo, hi) = (lo + seq_lo, hi + seq_hi);
        if name == "Heartbeat" {
            heartbeat = (lo + overhead, hi + overhead);
        }
        if name == "SetPoint" {
            // One row per kind of set point.
            for (index, (name, v)) in variants("SetPoint") {
                let (lo, hi) = reg.variant_size(index, &v);
                let (lo, hi) = (lo + seq_lo + 1, hi + seq_hi + 1);
                set_point_max = set_point_max.max(hi + overhead);
                writeln!(
                    out,
                    "| `HostFrame {{ msg: SetPoint({name}) }}` | {lo}–{hi} | {}–{} |",
                    lo + overhead,
                    hi + overhead
                )
                .unwrap();
            }
            continue;
        }
        writeln!(
            out,
            "| `HostFrame {{ msg: {name} }}` | {lo}–{hi} | {}–{} |",
            lo + overhead,
            hi + overhead
        )
        .unwrap();
    }
    let mut telemetry = (0, 0);
    for (index, (name, v)) in variants("DeviceMsg") {
        let (lo, hi) = reg.variant_size(index, &v);
        if name == "Telemetry" {
            telemetry = (lo + overhead, hi + overhead);
        }
        writeln!(
            out,
            "| `DeviceMsg::{name}` | {lo}–{hi} | {}–{} |",
            lo + overhead,
            hi + overhead
        )
        .unwrap();
    }
    let example = frame(&DeviceMsg::Telemetry(telemetry_example())).len();
    let rate = u32::from(DEFAULT_TELEMETRY_RATE_HZ) as usize;
    let bits = |frame_len: usize| frame_len * rate * 10;
    let pct = |bits: usize, baud: usize| (bits * 100).div_ceil(baud);
    let (lo, hi) = telemetry;
    writeln!(out).unwrap();
    writeln!(
        out,
        "Telemetry at the default {rate} Hz, 8N1 (10 bits per byte on the line):\n\n\
         | telemetry frame | bytes/s | bit/s | share of 460 800 baud | share of 921 600 baud |\n\
         |---|--:|--:|--:|--:|\n\
         | largest ({hi} bytes) | {} | {} | {} % | {} % |\n\
         | the example below ({example} bytes) | {} | {} | {} % | {} % |\n\
         | smallest ({lo} bytes) | {} | {} | {} % | {} % |\n",
        hi * rate,
        bits(hi),
        pct(bits(hi), 460_800),
        pct(bits(hi), 921_600),
        example * rate,
        bits(example),
        pct(bits(example), 460_800),
        pct(bits(example), 921_600),
        lo * rate,
        bits(lo),
        pct(bits(lo), 460_800),
        pct(bits(lo), 921_600),
    )
    .unwrap();
    writeln!(
        out,
        "Host to device, one set point per telemetry frame: at most {set_point_max} bytes per frame, \
         {} bytes/s, {} bit/s ({} % of 921 600 baud). A heartbeat frame is {}–{} bytes; one every \
         20 ms is at most {} bytes/s.",
        set_point_max * rate,
        bits(set_point_max),
        pct(bits(set_point_max), 921_600),
        heartbeat.0,
        heartbeat.1,
        heartbeat.1 * 50
    )
    .unwrap();
    out
}

fn replace_region(doc: &str, name: &str, body: &str) -> String {
    let begin = format!("<!-- BEGIN GENERATED {name} -->\n");
    let end = format!("<!-- END GENERATED {name} -->");
    let b = doc
        .find(&begin)
        .unwrap_or_else(|| panic!("docs/protocol.md lacks the line {begin:?}"))
        + begin.len();
    let e = doc[b..]
        .find(&end)
        .unwrap_or_else(|| panic!("docs/protocol.md lacks {end:?} after its BEGIN marker"))
        + b;
    format!("{}{}\n{}", &doc[..b], body.trim_end(), &doc[e..])
}

#[test]
fn protocol_md_is_up_to_date() {
    let path = doc_path();
    let doc = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    let mut fresh = doc.clone();
    fresh = replace_region(&fresh, "MESSAGES", &protocol_registry().render_markdown());
    fresh = replace_region(&fresh, "SIZES", &sizes());
    fresh = replace_region(&fresh, "EXAMPLES", &examples());
    if fresh == doc {
        return;
    }
    if std::env::var_os("LOADRIG_BLESS").is_some_and(|v| v == "1") {
        std::fs::write(&path, &fresh)
            .unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
        eprintln!("rewrote the generated sections of {}", path.display());
        return;
    }
    let line = doc
        .lines()
        .zip(fresh.lines())
        .position(|(a, b)| a != b)
        .unwrap_or_else(|| doc.lines().count().min(fresh.lines().count()))
        + 1;
    panic!(
        "docs/protocol.md is out of date with the code (first difference at line {line}).\n\
         Regenerate its generated sections with:\n\n    {BLESS}\n\n\
         then review the diff."
    );
}
