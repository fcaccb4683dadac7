// A misbehaving Foxglove viewer: for each case (all, or those named) a fresh connection
// (subprotocol foxglove.sdk.v1) that sends one bad thing, then records for 2 s the server's
// status messages and whether/how it closed the connection. Prints one JSON object.
//   node bad_viewer.cjs ws://127.0.0.1:PORT [CASE...]
const crypto = require("crypto");
const WebSocket = require("ws");
const url = process.argv[2];
const only = process.argv.slice(3);
const HUGE = 10 * 1000 * 1000;
const cases = {
  garbage_text: (ws) => ws.send("this is not JSON {"),
  unknown_op: (ws) => ws.send(JSON.stringify({ op: "frobnicate", x: 1 })),
  unknown_channel: (ws) => ws.send(JSON.stringify(
    { op: "subscribe", subscriptions: [{ id: 7, channelId: 987654 }] })),
  unknown_subscription: (ws) => ws.send(JSON.stringify(
    { op: "unsubscribe", subscriptionIds: [424242] })),
  garbage_binary: (ws) => ws.send(crypto.randomBytes(64)),
  huge_frame: (ws) => ws.send(Buffer.alloc(HUGE, 0x41)),
  invalid_utf8: (ws) => ws.send(Buffer.from([0x7b, 0xff, 0xfe, 0x7d]), { binary: false }),
};
function run(name, send) {
  return new Promise((resolve) => {
    const result = { statuses: [], closed: null, error: null, byServer: true, openMs: null };
    let sentAt = 0;
    const ws = new WebSocket(url, ["foxglove.sdk.v1"], { maxPayload: 256 * 1024 * 1024 });
    let sent = false;
    ws.on("message", (data, isBinary) => {
      if (isBinary) return;
      const msg = JSON.parse(data.toString());
      if (msg.op === "serverInfo" && !sent) {
        sent = true;
        sentAt = Date.now();
        send(ws);
        setTimeout(() => {
          if (result.closed === null) { result.byServer = false; ws.close(1000); }
        }, 2000);
      } else if (msg.op === "status") {
        result.statuses.push({ level: msg.level, message: msg.message });
      }
    });
    ws.on("error", (e) => { result.error = String(e); });
    ws.on("close", (code) => {
      if (result.closed === null) result.closed = sent ? code : -1;
      result.openMs = sent ? Date.now() - sentAt : null;
      resolve([name, result]);
    });
  });
}
(async () => {
  const out = {};
  for (const [name, send] of Object.entries(cases)) {
    if (only.length && !only.includes(name)) continue;
    const [n, r] = await run(name, send);
    out[n] = r;
  }
  console.log(JSON.stringify(out));
})();
