// Server-Sent Events from /api/events, read over fetch() so the bearer token travels in the
// Authorization header (EventSource cannot set headers). Reconnects with Last-Event-ID and a
// capped backoff; reports "live" / "reconnecting" for the status dot in the top bar.

import { authHeaders } from "./api.js";

/** Split an SSE byte stream into events. Pure: feed(text) returns complete events. */
export class SseParser {
  constructor() {
    this.buf = "";
    this.lastId = null;
  }

  feed(text) {
    this.buf += text;
    const out = [];
    for (;;) {
      const m = /\r?\n\r?\n/.exec(this.buf);
      if (!m) break;
      const block = this.buf.slice(0, m.index);
      this.buf = this.buf.slice(m.index + m[0].length);
      let event = "message";
      const data = [];
      let id = null;
      for (const line of block.split(/\r?\n/)) {
        if (!line || line.startsWith(":")) continue; // keep-alive comment
        const i = line.indexOf(":");
        const field = i < 0 ? line : line.slice(0, i);
        let value = i < 0 ? "" : line.slice(i + 1);
        if (value.startsWith(" ")) value = value.slice(1);
        if (field === "event") event = value;
        else if (field === "data") data.push(value);
        else if (field === "id") id = value;
      }
      if (id !== null) this.lastId = id;
      if (data.length) out.push({ event, id, data: data.join("\n") });
    }
    return out;
  }
}

export class EventStream {
  constructor(onEvent, onState) {
    this.onEvent = onEvent;
    this.onState = onState || (() => {});
    this.lastId = null;
    this.stopped = false;
    this.ctrl = null;
  }

  start() {
    this.loop();
    return this;
  }

  stop() {
    this.stopped = true;
    if (this.ctrl) this.ctrl.abort();
  }

  async loop() {
    let backoff = 500;
    while (!this.stopped) {
      this.ctrl = new AbortController();
      try {
        const headers = authHeaders({ Accept: "text/event-stream" });
        if (this.lastId) headers["Last-Event-ID"] = this.lastId;
        const resp = await fetch("/api/events", { headers, signal: this.ctrl.signal, cache: "no-store" });
        if (!resp.ok) throw new Error(`events: HTTP ${resp.status}`);
        this.onState("live");
        backoff = 500;
        const parser = new SseParser();
        const reader = resp.body.pipeThrough(new TextDecoderStream()).getReader();
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          for (const ev of parser.feed(value)) {
            let data;
            try { data = JSON.parse(ev.data); } catch (_) { continue; }
            this.onEvent(ev.event, data);
          }
          if (parser.lastId) this.lastId = parser.lastId;
        }
      } catch (e) {
        if (this.stopped) return;
      }
      if (this.stopped) return;
      this.onState("reconnecting");
      await new Promise((r) => setTimeout(r, backoff));
      backoff = Math.min(backoff * 2, 8000);
    }
  }
}
