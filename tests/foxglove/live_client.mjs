// A Foxglove WebSocket client written by someone else (@foxglove/ws-protocol's
// FoxgloveClient on the `ws` package): connects to `qrm monitor --foxglove`,
// subscribes to every channel it advertises, and prints, as one JSON line,
// the advertisements and the first N messages of /qrm/state (raw text).
// With RATE, halfway through it asks the server for that state rate
// (parameter `state_hz`) and notes the step the answer came at.
//
//   node live_client.mjs ws://127.0.0.1:PORT N [RATE]
import protocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = protocol;

const [url, wanted, rate] = process.argv.slice(2);
const want = Number(wanted);
const ws = new WebSocket(url, ["foxglove.sdk.v1"]);
const client = new FoxgloveClient({ ws });
const topics = new Map();
const out = { advertised: [], counts: {}, state: [], parameters: [] };
let asked = false;

function done(code) {
  console.log(JSON.stringify(out));
  process.exit(code);
}

client.on("advertise", (channels) => {
  for (const c of channels) {
    out.advertised.push({
      topic: c.topic,
      encoding: c.encoding,
      schemaName: c.schemaName,
      schemaEncoding: c.schemaEncoding,
      schema: JSON.parse(c.schema),
    });
    topics.set(client.subscribe(c.id), c.topic);
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const topic = topics.get(subscriptionId);
  out.counts[topic] = (out.counts[topic] ?? 0) + 1;
  if (topic === "/qrm/state") {
    out.state.push(new TextDecoder().decode(data));
    if (rate && !asked && out.state.length >= want / 2) {
      asked = true;
      client.setParameters([{ name: "state_hz", value: Number(rate) }], "rate");
    }
    if (out.state.length >= want && (out.counts["/qrm/latency"] ?? 0) > 0) done(0);
  }
});
client.on("parameterValues", ({ parameters, id }) => {
  out.parameters.push({ id, parameters, at: out.state.length });
});
client.on("error", (e) => console.error("client error:", e?.message ?? e));
ws.on("close", () => done(out.state.length >= want ? 0 : 1));
// A hang guard: the test waits for the messages, however long the machine takes.
setTimeout(() => done(1), 120000);
