// Connects to the station's Foxglove bridge with Foxglove's own client
// library (@foxglove/ws-protocol, the protocol code of the Foxglove app),
// subscribes to the session's channels and counts what arrives.
//
//   node check.js ws://127.0.0.1:8765 [seconds] [subprotocol]
//
// The subprotocol defaults to the library's own ("foxglove.websocket.v1",
// what PlotJuggler's bridge plugin asks for too); "foxglove.sdk.v1" is what
// the Foxglove SDK and newer Foxglove apps ask for.
//
// Prints one JSON object: the server's name and capabilities, the channels
// advertised (topic, encoding, schema name, schema encoding), messages per
// topic per second, and the first /telemetry message decoded.
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const url = process.argv[2] || "ws://127.0.0.1:8765";
const seconds = Number(process.argv[3] || 5);
const subprotocol = process.argv[4] || FoxgloveClient.SUPPORTED_SUBPROTOCOL;
const ws = new WebSocket(url, [subprotocol]);
const client = new FoxgloveClient({ ws });
const out = { url, subprotocol, channels: [], per_s: {} };
ws.on("open", () => {
  out.accepted_subprotocol = ws.protocol;
});
const topicOf = new Map();
const counts = {};
let started = null;
const decoder = new TextDecoder();

client.on("error", (e) => {
  out.error = String(e && e.message ? e.message : e);
});
client.on("serverInfo", (info) => {
  out.server = { name: info.name, capabilities: info.capabilities, encodings: info.supportedEncodings };
});
client.on("advertise", (channels) => {
  for (const c of channels) {
    out.channels.push({ topic: c.topic, encoding: c.encoding, schemaName: c.schemaName, schemaEncoding: c.schemaEncoding });
    const sub = client.subscribe(c.id);
    topicOf.set(sub, c.topic);
  }
  if (started === null) {
    started = Date.now();
    setTimeout(finish, seconds * 1000);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const topic = topicOf.get(subscriptionId) || `?${subscriptionId}`;
  counts[topic] = (counts[topic] || 0) + 1;
  if (topic === "/telemetry" && !out.first_telemetry) {
    out.first_telemetry = JSON.parse(decoder.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength)));
  }
});

function finish() {
  const s = (Date.now() - started) / 1000;
  for (const [t, n] of Object.entries(counts)) out.per_s[t] = Math.round(n / s);
  console.log(JSON.stringify(out, null, 1));
  client.close();
  process.exit(out.per_s["/telemetry"] > 0 ? 0 : 1);
}
setTimeout(() => {
  if (started === null) {
    out.error = out.error || "no channels advertised within 10 s";
    console.log(JSON.stringify(out, null, 1));
    process.exit(1);
  }
}, 10000);
