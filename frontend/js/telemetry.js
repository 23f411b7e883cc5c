// The live telemetry socket of one session: frames in, commands out, heartbeat, frame rate.
//
// The server pushes single frames or batches `{"frames": [...]}`, answers our messages with
// `{"type": "ack", "of": <our type>, ...}` or `{"type": "error", "detail": ...}`, and says
// `{"type": "end"}` when the session's loop has ended. We send a heartbeat every second: the
// backend runs the session's link-loss policy when every controlling client has been silent
// for longer than its timeout, so a closed laptop lid must not leave the robot assisting.
// Besides the timer, an arriving message sends a heartbeat when one is due: browsers throttle
// the timers of a hidden tab (to once a minute after five minutes), not its socket events.
// A socket that drops while the session is still live is reopened (1, 2, 4, 5, 5 ... s).

/** Frames per second over a sliding one-second window. */
export class RateMeter {
  constructor(windowMs = 1000) {
    this.windowMs = windowMs;
    /** @type {number[]} */
    this.times = [];
  }

  add(count, now = performance.now()) {
    for (let i = 0; i < count; i += 1) this.times.push(now);
    this.trim(now);
  }

  trim(now) {
    let drop = 0;
    while (drop < this.times.length && now - this.times[drop] > this.windowMs) drop += 1;
    if (drop) this.times.splice(0, drop);
  }

  /** Frames received in the last window, per second. */
  rate(now = performance.now()) {
    this.trim(now);
    return (this.times.length * 1000) / this.windowMs;
  }
}

/**
 * The telemetry URL of a session, on the page's own host (ws: or wss: to match the page).
 * @param {number|string} sessionId
 * @param {{ticket: string} | string} auth a single-use stream ticket (POST /api/stream-tickets;
 *   the dashboard's way: no bearer token in a URL), or a bearer token (scripts)
 * @param {{rateHz?: number, format?: string, control?: boolean, device?: string, takeControl?: boolean}} [options]
 *   `control: false` observes; `device` names this screen (kept across a reload);
 *   `takeControl` makes this socket the session's only controlling one
 */
export function telemetryUrl(sessionId, auth, { rateHz = 50, format = "json", control = true, device = "", takeControl = false } = {}) {
  const scheme = window.location.protocol === "https:" ? "wss" : "ws";
  const credential = typeof auth === "string" ? { token: auth } : { ticket: auth.ticket };
  const query = new URLSearchParams({ ...credential, rate_hz: String(rateHz), format, control: String(control) });
  if (device) query.set("device", device);
  if (takeControl && control) query.set("take_control", "true");
  return `${scheme}://${window.location.host}/ws/sessions/${sessionId}/telemetry?${query}`;
}

/**
 * Which of our requests a reply answers: the one its `of` names, else (an error, which does
 * not say) the oldest one waiting; the server answers one message at a time, in order.
 */
export function matchReply(reply, pending) {
  if (typeof reply.of === "string") {
    const index = pending.findIndex((p) => p.type === reply.of);
    return index >= 0 ? pending.splice(index, 1)[0] : { type: reply.of };
  }
  return pending.shift() ?? null;
}

export class TelemetryClient {
  /**
   * @param {{
   *   url: () => string | Promise<string>,
   *   onFrame: (frame: object) => void,
   *   onReply?: (reply: {type: string, detail: unknown}, request: {type: string} | null) => void,
   *   onNotice?: (message: {type: string, detail?: unknown}) => void,
   *   onStatus?: (status: "connecting" | "open" | "closed" | "refused", info?: string) => void,
   *   shouldReconnect?: () => boolean,
   *   heartbeatMs?: number,
   * }} options `url` is called at every (re)connection, so it picks up a renewed token
   */
  constructor({ url, onFrame, onReply = () => {}, onNotice = () => {}, onStatus = () => {}, shouldReconnect = () => true, heartbeatMs = 1000 }) {
    this.url = url;
    this.onFrame = onFrame;
    this.onReply = onReply;
    this.onNotice = onNotice;
    this.onStatus = onStatus;
    this.shouldReconnect = shouldReconnect;
    this.heartbeatMs = heartbeatMs;
    this.meter = new RateMeter();
    /** @type {WebSocket | null} */
    this.socket = null;
    this.closedByUs = false;
    this.retries = 0;
    this.heartbeat = null;
    this.retryTimer = null;
    /** @type {{type: string, at: number}[]} requests waiting for an answer */
    this.pending = [];
    this.frames = 0;
    this.heartbeatAt = 0;
    /** @type {number | null} end-to-end latency of the last frame, ms (from its sent_at) */
    this.latencyMs = null;
  }

  get open() {
    return this.socket !== null && this.socket.readyState === WebSocket.OPEN;
  }

  async connect() {
    this.closedByUs = false;
    clearTimeout(this.retryTimer);
    this.onStatus("connecting");
    let url;
    try {
      url = await this.url(); // a fresh single-use ticket at every (re)connection
    } catch (err) {
      this.onStatus("closed", String(err?.message ?? err));
      if (!this.closedByUs && this.shouldReconnect()) {
        const delay = Math.min(5000, 1000 * 2 ** this.retries);
        this.retries += 1;
        this.retryTimer = setTimeout(() => this.connect(), delay);
      }
      return;
    }
    if (this.closedByUs) return;
    const socket = new WebSocket(url);
    this.socket = socket;
    socket.addEventListener("open", () => {
      this.retries = 0;
      this.onStatus("open");
      clearInterval(this.heartbeat);
      this.heartbeat = setInterval(() => this.send({ type: "heartbeat" }), this.heartbeatMs);
      this.send({ type: "heartbeat" });
    });
    socket.addEventListener("message", (event) => this.receive(event.data));
    socket.addEventListener("close", (event) => {
      if (this.socket !== socket) return;
      clearInterval(this.heartbeat);
      this.socket = null;
      this.pending = [];
      // 1008 (policy) and 44xx: the server refused us (token, role, unknown session)
      const refused = event.code === 1008 || (event.code >= 4400 && event.code < 4500);
      if (refused) {
        this.onStatus("refused", event.reason || `code ${event.code}`);
        return;
      }
      this.onStatus("closed", event.reason || `code ${event.code}`);
      if (!this.closedByUs && this.shouldReconnect()) {
        const delay = Math.min(5000, 1000 * 2 ** this.retries);
        this.retries += 1;
        this.retryTimer = setTimeout(() => this.connect(), delay);
      }
    });
  }

  close() {
    this.closedByUs = true;
    clearTimeout(this.retryTimer);
    clearInterval(this.heartbeat);
    const socket = this.socket;
    this.socket = null;
    this.pending = [];
    if (socket) socket.close(1000, "client closed");
    this.onStatus("closed", "closed");
  }

  /**
   * Send one message; false when the socket is not open (the caller falls back to REST).
   * @param {{type: string}} message
   */
  send(message) {
    if (!this.open) return false;
    this.socket.send(JSON.stringify(message));
    if (message.type === "heartbeat") this.heartbeatAt = performance.now();
    if (message.type !== "heartbeat") this.pending.push({ type: message.type, at: performance.now() });
    return true;
  }

  /** @param {string | ArrayBuffer | Blob} data */
  receive(data) {
    if (performance.now() - this.heartbeatAt >= this.heartbeatMs) this.send({ type: "heartbeat" });
    if (typeof data !== "string") return; // we ask for format=json
    let message;
    try {
      message = JSON.parse(data);
    } catch {
      return;
    }
    if (message === null || typeof message !== "object") return;
    if (message.type === "ack" || message.type === "error") {
      const request = matchReply(message, this.pending);
      if (request && request.type === "heartbeat" && message.type === "ack") return;
      this.onReply(message, request);
      return;
    }
    if (typeof message.type === "string") {
      // not a frame (frames have no type): "end", or whatever a newer server adds
      this.onNotice(message);
      return;
    }
    const frames = Array.isArray(message.frames) ? message.frames : [message];
    this.meter.add(frames.length);
    this.frames += frames.length;
    for (const frame of frames) {
      if (frame && typeof frame === "object") this.onFrame(frame);
    }
    const last = frames[frames.length - 1];
    if (last && typeof last.sent_at === "number") {
      this.latencyMs = Date.now() - last.sent_at * 1000;
    }
  }

  /** Frames per second received over the last second. */
  get fps() {
    return this.meter.rate();
  }
}
