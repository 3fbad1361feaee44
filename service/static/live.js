// The map's live feed: server-sent events from GET /maps/{map}/events, read with fetch so the request carries
// the tab's bearer token like every other call (EventSource cannot send an Authorization header).
//
// The service ends each stream after a while (so its own shutdown never waits on a viewer) and the feed
// subscribes again; it also comes back after a dropped connection, waiting longer after each failure. A
// refused key (401/403) or a map that is gone (404) stops it: the caller is told, and decides.

import { token } from "./api.js";

/** Parse the text/event-stream `chunk` buffer; returns [complete events, the unfinished rest]. */
function parse(buffer) {
  const events = [];
  const blocks = buffer.split("\n\n");
  const rest = blocks.pop();
  for (const block of blocks) {
    let event = "message";
    const data = [];
    for (const line of block.split("\n")) {
      if (line.startsWith(":")) continue; // a keep-alive comment
      const colon = line.indexOf(":");
      const field = colon < 0 ? line : line.slice(0, colon);
      const value = colon < 0 ? "" : line.slice(colon + 1).replace(/^ /, "");
      if (field === "event") event = value;
      else if (field === "data") data.push(value);
    }
    if (data.length) events.push({ event, data: JSON.parse(data.join("\n")) });
  }
  return [events, rest];
}

/**
 * Follow the map's feed: `onEvent({event, data})` for each event, `onState(state, detail)` with "connecting",
 * "live", "retrying" or "stopped". Returns a function that stops it.
 */
export function subscribe(mapName, { onEvent, onState }) {
  const controller = new AbortController();
  let failures = 0;
  let stopped = false;

  async function once() {
    const headers = { Accept: "text/event-stream" };
    const t = token();
    if (t) headers.Authorization = `Bearer ${t}`;
    const response = await fetch(`maps/${encodeURIComponent(mapName)}/events`, { headers, signal: controller.signal });
    if ([401, 403, 404].includes(response.status)) {
      stopped = true;
      onState("stopped", `the live feed was refused (${response.status})`);
      return;
    }
    if (!response.ok || !response.body) throw new Error(`live feed: HTTP ${response.status}`);
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return;
      buffer += value;
      let events;
      [events, buffer] = parse(buffer);
      for (const message of events) {
        if (message.event === "ready") { failures = 0; onState("live"); }
        if (message.event === "closed" && !message.data.retry) {
          stopped = true;
          onState("stopped", message.data.reason);
        }
        onEvent(message);
      }
    }
  }

  (async () => {
    while (!stopped && !controller.signal.aborted) {
      onState("connecting");
      try {
        await once();
      } catch (error) {
        if (controller.signal.aborted) return;
        failures += 1;
        onState("retrying", error.message);
      }
      if (stopped || controller.signal.aborted) return;
      // At once after a stream the service ended; after failures, 1 s, 2 s, 4 s … up to 30 s.
      const wait = failures ? Math.min(30000, 1000 * 2 ** (failures - 1)) : 0;
      await new Promise((resolve) => setTimeout(resolve, wait));
    }
  })();
  return () => { stopped = true; controller.abort(); };
}
