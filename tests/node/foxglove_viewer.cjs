// A Foxglove viewer for the tests: Foxglove's own protocol client (@foxglove/ws-protocol)
// connects, subscribes to every channel advertised, decodes each message with the schema the
// server advertised (JSON, or protobuf via protobufjs from the FileDescriptorSet), and on
// SIGTERM (or when the server closes the connection) writes what it saw as JSON; on SIGUSR1
// it writes what it saw so far and goes on.
//   node foxglove_viewer.cjs ws://127.0.0.1:PORT OUT.json
const fs = require("fs");
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const [url, outPath] = process.argv.slice(2);
const channels = new Map(); // channel id -> {channel, decode}
const bySubscription = new Map(); // subscription id -> channel id
const seen = {}; // topic -> {count, samples: [...]}
const statuses = [];
const KEEP = new Set(["tf", "pose", "state", "log", "events"]); // all kept; others: 2 + latest

function decoder(ch) {
  if (ch.encoding === "json") {
    const text = new TextDecoder();
    return (data) => JSON.parse(text.decode(data));
  }
  if (ch.encoding === "protobuf") {
    const bin = Buffer.from(ch.schema, "base64");
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(bin));
    const type = root.lookupType(ch.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number, defaults: true });
  }
  return () => null;
}

// foxglove-sdk servers speak the protocol under the name "foxglove.sdk.v1" (the same
// messages as ws-protocol's "foxglove.websocket.v1"); since 0.7.5 the client leaves the
// subprotocol to the WebSocket it is given.
const client = new FoxgloveClient({ ws: new WebSocket(url, ["foxglove.sdk.v1"]) });
client.on("open", () => console.log("viewer connected"));
client.on("serverInfo", (info) => console.log("viewer ready", info.name));
client.on("status", (s) => statuses.push(s));
client.on("error", (e) => console.log("viewer error", String(e)));
client.on("advertise", (list) => {
  for (const ch of list) {
    channels.set(ch.id, { channel: ch, decode: decoder(ch) });
    bySubscription.set(client.subscribe(ch.id), ch.id);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const { channel, decode } = channels.get(bySubscription.get(subscriptionId));
  const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
  const entry = (seen[channel.topic] ??= { count: 0, samples: [] });
  entry.count += 1;
  const kind = channel.topic.split("/").pop();
  if (KEEP.has(kind) || entry.samples.length < 2) entry.samples.push(decode(bytes));
  else entry.samples[2] = decode(bytes); // and the latest
});
function write() {
  const out = {
    channels: [...channels.values()].map(({ channel }) => ({
      topic: channel.topic, encoding: channel.encoding, schemaName: channel.schemaName,
      schemaEncoding: channel.schemaEncoding, schema: channel.schema,
    })),
    messages: seen,
    statuses,
  };
  fs.writeFileSync(outPath + ".tmp", JSON.stringify(out));
  fs.renameSync(outPath + ".tmp", outPath);
}
function finish() {
  write();
  process.exit(0);
}
process.on("SIGUSR1", write);
client.on("close", finish); // the server went away: what was seen so far
process.on("SIGTERM", finish);
process.on("SIGINT", finish);
