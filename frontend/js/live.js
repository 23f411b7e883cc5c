// The live view of a running session: safety badge, phase, readouts, events, the bedside
// figures (bedside.js) and the uPlot charts with their markers (livechart.js).
//
// Frames arrive at up to the loop rate; `onFrame` only stores them (and changes the safety
// badge at once, the one value that must never wait), and `render`, called once per
// animation frame, writes the readouts and redraws the charts. When no frame has arrived for
// `STALE_MS` the badge is greyed out and falls back to the state the REST poll reports, so a
// frozen stream never shows a reassuring "ok". The safety supervisor reports "warning" for
// the ticks a limit acted, often one frame at a time: the badge holds a state for `HOLD_MS`
// unless a worse one comes, so a warning is seen instead of flickering by in 20 ms. Every
// badge change is ordered by the loop's tick count (safetyclock.js): a frame, a poll reply or
// the e-stop's reply older than the state shown is not allowed to change it, so a late "ok"
// never undoes a stop.

import { byTestId, fillSelect, el } from "./dom.js";
import { MISSING, formatNumber } from "./format.js";
import { eventSentence, linkLossMode, linkLossWords, vocabulary } from "./vocabulary.js";
import { Bedside } from "./bedside.js";
import { ChartGroup, LiveChart, WINDOW_S } from "./livechart.js";
import { SafetyClock } from "./safetyclock.js";

export const STALE_MS = 1500;
export const HOLD_MS = 1000;
const MAX_EVENTS = 30;
const SAFETY_MARK_S = 10;
const ROBOT = "#0b61d8";
const PATIENT = "#c2410c";

const CHARTS = {
  angle: {
    yLabel: "angle (°)",
    minSpan: 5,
    series: [
      { key: "q_deg", label: "angle", color: ROBOT },
      { key: "q_ref_deg", label: "reference", color: "#57606a", dash: [8, 5] },
    ],
  },
  torque: {
    yLabel: "torque (N·m)",
    minSpan: 1,
    series: [
      { key: "tau_robot_nm", label: "robot", color: ROBOT },
      { key: "tau_user_est_nm", label: "patient (est.)", color: PATIENT, dash: [8, 5] },
    ],
  },
  stiffness: {
    yLabel: "stiffness (N·m/rad)",
    minSpan: 5,
    driverKey: "k_driver",
    series: [
      { key: "k_robot_nm_per_rad", label: "robot", color: ROBOT },
      { key: "k_user_est_nm_per_rad", label: "patient (est.)", color: PATIENT, dash: [8, 5] },
    ],
  },
};

const READOUTS = {
  "q-deg": "q_deg",
  "q-ref-deg": "q_ref_deg",
  "tau-robot": "tau_robot_nm",
  "tau-user": "tau_user_est_nm",
  "k-robot": "k_robot_nm_per_rad",
  "k-user": "k_user_est_nm_per_rad",
};

/** A stop's key: its kind and its loop time (the stream's row and the REST poll's agree). */
function stopKey(stop) {
  return `${stop.kind}|${typeof stop.t_s === "number" ? stop.t_s.toFixed(2) : ""}`;
}

/** "12:01:03": a server time (unix s) as a time of day on this screen; "" for none. */
export function clockOf(unixS) {
  if (typeof unixS !== "number" || !Number.isFinite(unixS)) return "";
  const d = new Date(unixS * 1000);
  const two = (n) => String(n).padStart(2, "0");
  return `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`;
}

export class LivePanel {
  constructor(root = document) {
    this.root = root;
    this.badge = byTestId("safety-state", root);
    this.events = byTestId("safety-events", root);
    this.notices = byTestId("safety-notices", root);
    this.jointSelect = byTestId("plot-joint", root);
    this.bedside = new Bedside(byTestId("effort-gauges", root), root);
    this.hosts = {
      angle: byTestId("plot-angle", root),
      torque: byTestId("plot-torque", root),
      stiffness: byTestId("plot-stiffness", root),
    };
    this.group = new ChartGroup({ onModeChange: (following) => this.showMode(following) });
    this.charts = {};
    this.jointSelect.addEventListener("change", () => {
      this.rebuildCharts();
      this.changed = true;
    });
    window.addEventListener("resize", () => {
      for (const c of this.group.charts) c.resize();
    });
    byTestId("chart-pause", root).addEventListener("click", () => this.group.hold());
    byTestId("chart-follow", root).addEventListener("click", () => this.group.follow());
    const scroll = byTestId("chart-scroll", root);
    scroll.addEventListener("input", () => {
      const first = this.group.oldest + WINDOW_S;
      const last = this.group.newest;
      this.group.scrollTo(first + (Number(scroll.value) / 1000) * Math.max(0, last - first));
    });
    this.reset();
  }

  /** Live or held: the buttons, the scroll bar and the mode line say which. */
  showMode(following) {
    byTestId("chart-pause", this.root).hidden = !following;
    byTestId("chart-follow", this.root).hidden = following;
    byTestId("chart-scroll-label", this.root).hidden = following;
    if (following) byTestId("chart-scroll", this.root).value = "1000";
    this.modeChanged = true;
  }

  /**
   * Forget everything shown (another session was selected).
   * @param {{actuated?: string[], speedKmh?: number|null, ceiling?: number} | null} session
   */
  reset(session = null) {
    /** @type {Map<string, {t: number[], rows: object[]}>} frames per joint, for a joint switch */
    this.history = new Map();
    this.joints = [];
    fillSelect(this.jointSelect, [], null);
    this.lastFrame = null;
    this.lastFrameAt = 0;
    this.activeEvents = new Set();
    this.markedAt = new Map();
    this.events.replaceChildren();
    this.notices.replaceChildren();
    this.noticeKey = "";
    /** @type {Map<string, HTMLElement>} the row of each stop, by kind and time */
    this.stopRows = new Map();
    /** @type {HTMLElement | null} the stop that holds now: a repeat of its kind joins it */
    this.openStop = null;
    /** @type {Map<string, {row: HTMLElement, count: number, first: string, episode: number}>} repeats, by kind and joint */
    this.repeats = new Map();
    /** @type {Set<string>} details already listed (a batch repeats them on every frame) */
    this.detailsSeen = new Set();
    this.resetSeen = false;
    /** stops and resets counted: repeats of one kind join one row within an episode */
    this.episode = 0;
    this.badgeKey = "";
    this.fallback = null;
    this.safety = null;
    this.lastSafety = null;
    this.runState = null;
    this.held = { state: null, until: 0 };
    /** the loop tick of the newest safety state shown: nothing older may change the badge */
    this.clock = new SafetyClock();
    this.changed = true;
    this.modeChanged = true;
    this.setBadge(null, true);
    this.bedside.reset(session ?? {});
    this.group.reset();
    this.rebuildCharts();
  }

  /** Charts of the selected joint, filled from the frames kept so far. */
  rebuildCharts() {
    for (const c of this.group.charts) c.plot?.destroy();
    for (const host of Object.values(this.hosts)) host.replaceChildren();
    this.group.charts = [];
    this.charts = {};
    for (const [name, spec] of Object.entries(CHARTS)) {
      const chart = new LiveChart(this.hosts[name], spec);
      this.group.add(chart);
      this.charts[name] = chart;
    }
    const kept = this.history.get(this.jointSelect.value);
    if (kept) {
      for (let i = 0; i < kept.t.length; i += 1) {
        for (const chart of this.group.charts) chart.push(kept.t[i], kept.rows[i]);
      }
    }
  }

  /** A marker on every chart: guidance/effort changed, paused, e-stop, a safety event. */
  mark(kind, label, t = this.lastFrame?.t) {
    if (typeof t === "number") this.group.mark(t, kind, label);
  }

  /** @param {{t?: number, step?: number, phase_pct?: number, run_state?: string, safety?: {state?: string, events?: string[]}, joints?: object}} frame */
  onFrame(frame) {
    this.lastFrame = frame;
    this.lastFrameAt = performance.now();
    this.changed = true;
    // a frame of a status older than the state shown keeps the badge (its samples still count)
    const state = this.clock.take(frame.loop_tick) ? (frame.safety?.state ?? null) : this.safety;
    this.safety = state;
    this.hold(state, this.lastFrameAt);
    this.setBadge(this.held.state, false);
    this.logEvents(frame.t, frame.safety?.events);
    this.listDetails(frame.safety?.event_details, frame.sent_at);
    if (state !== "stopped" && state !== "estop") this.openStop = null;
    const noHelp = state === "stopped" || state === "estop" || frame.assistance_scale === 0;
    this.showNotices(frame.safety?.notices, noHelp);
    const joints = frame.joints && typeof frame.joints === "object" ? frame.joints : {};
    const names = Object.keys(joints);
    if (names.some((j) => !this.joints.includes(j))) {
      const before = this.jointSelect.value;
      this.joints = [...new Set([...this.joints, ...names])];
      fillSelect(this.jointSelect, this.joints.map((j) => [j, j]), this.joints.includes("knee") ? "knee" : this.joints[0]);
      if (this.jointSelect.value !== before) this.rebuildCharts();
    }
    if (typeof frame.t !== "number") return;
    const run = frame.run_state ?? null;
    if (this.runState !== null && run !== this.runState) {
      if (run === "paused") this.mark("pause", "paused", frame.t);
      else if (this.runState === "paused" && run === "running") this.mark("resume", "resumed", frame.t);
    }
    this.runState = run;
    if (state === "estop" && this.lastSafety !== "estop") this.mark("estop", "E-STOP", frame.t);
    this.lastSafety = state;
    this.group.gaitPhase(frame.t, frame.gait_phase);
    this.bedside.onFrame(frame);
    for (const [joint, values] of Object.entries(joints)) {
      if (!values || typeof values !== "object") continue;
      values.step = frame.step;
      let kept = this.history.get(joint);
      if (!kept) {
        kept = { t: [], rows: [] };
        this.history.set(joint, kept);
      }
      if (kept.t.length && frame.t < kept.t[kept.t.length - 1]) {
        kept.t.length = 0;
        kept.rows.length = 0;
      }
      kept.t.push(frame.t);
      kept.rows.push(values);
      if (kept.t.length > 180_000) {
        kept.t.splice(0, 10_000);
        kept.rows.splice(0, 10_000);
      }
      if (joint === this.jointSelect.value) for (const chart of this.group.charts) chart.push(frame.t, values);
    }
  }

  /** Hold `state` for HOLD_MS, unless a worse one comes or the hold is over. */
  hold(state, now) {
    const rank = (s) => vocabulary.safetyStates.indexOf(s);
    if (now >= this.held.until || rank(state) >= rank(this.held.state)) {
      this.held = { state, until: now + HOLD_MS };
    }
  }

  /**
   * The e-stop's reply for this session (`acknowledged[id]`: the tick its loop acted on the
   * press at, and the value it acted on): "estop" at once, and no message of a status read
   * before that tick (a poll sent before the press, a frame already on its way) may change
   * the badge any more.
   * @param {{tick?: number, estop?: boolean} | null | undefined} ack
   */
  noteEstop(ack) {
    if (!ack || ack.estop !== true || !this.clock.stoppedAt(ack.tick)) return;
    this.safety = "estop";
    this.hold("estop", performance.now());
    this.setBadge(this.held.state, this.stale);
  }

  /**
   * The low-priority notices standing (ROM warnings with hysteresis): a quiet list that
   * clears by itself, not a badge that never does.
   */
  showNotices(notices, noHelp = false) {
    const list = Array.isArray(notices) ? notices : [];
    // while the robot gives no help, a notice must not say "assistance continues": it says
    // the vocabulary's sentence and that the robot is at zero torque
    const text = (n) => (noHelp ? `${eventSentence(n)}: the robot gives no help now` : String(n?.message ?? ""));
    const key = `${noHelp}\n${list.map((n) => n?.message ?? "").join("\n")}`;
    if (key === this.noticeKey) return;
    this.noticeKey = key;
    this.notices.replaceChildren(...list.map((n) => el("li", { "data-priority": n?.priority ?? "low" }, text(n))));
  }

  /**
   * A stop the server reports (it may predate this page's socket, or be the same stop the
   * stream listed): one row per stop, keyed by its kind and time like the stream's rows.
   * @param {{kind: string, joint?: string|null, value?: number|null, limit?: number|null, t_s?: number, message?: string, again?: boolean}} stop
   */
  noteStop(stop, sentAt = null) {
    this.stopRow(stop, sentAt);
  }

  /** The row of one stop: new, or the one already listed for it (or for its kind while it holds). */
  stopRow(detail, sentAt) {
    const key = stopKey(detail);
    const known = this.stopRows.get(key);
    if (known) return known;
    if (this.openStop && this.openStop.dataset.kind === detail.kind) {
      // the same stop pressed or tripped again while it still holds (the button and the
      // socket, two screens): one row, counted
      const count = Number(this.openStop.dataset.count) + 1;
      this.openStop.dataset.count = String(count);
      this.openStop.querySelector(".count").textContent = ` ×${count}`;
      this.stopRows.set(key, this.openStop);
      return this.openStop;
    }
    const again = Boolean(detail.again) || this.resetSeen;
    const words = `${again ? "stopped again: " : ""}${eventSentence(detail)}`;
    const stamp = clockOf(sentAt);
    const row = el(
      "li",
      { class: "stop", "data-testid": "stop-event", "data-kind": detail.kind, "data-count": "1" },
      [`${stamp ? `${stamp} ` : ""}${typeof detail.t_s === "number" ? `(t = ${detail.t_s.toFixed(2)} s) ` : ""}${words}`, el("span", { class: "count" }, "")],
    );
    this.events.prepend(row);
    this.stopRows.set(key, row);
    this.openStop = row;
    this.episode += 1;
    return row;
  }

  /**
   * The stream's events in the vocabulary's words, newest first: a stop gets a row of its
   * own (kept for the session), a repeat of the same kind at the same joint since the last
   * stop or reset joins its row with a count and a time span ("×30, 12:01:03–12:01:19").
   * @param {Array<{kind: string, joint?: string|null, value?: number|null, limit?: number|null, t_s?: number, message?: string}>} details
   * @param {number} [sentAt] the frame's server time, unix s
   */
  listDetails(details, sentAt) {
    if (!Array.isArray(details)) return;
    for (const detail of details) {
      if (!detail || typeof detail.kind !== "string") continue;
      const seen = `${detail.kind}|${detail.joint ?? ""}|${detail.t_s}|${detail.message ?? ""}`;
      if (this.detailsSeen.has(seen)) continue;
      this.detailsSeen.add(seen);
      if (vocabulary.stopKinds.has(detail.kind)) {
        this.stopRow(detail, sentAt);
        this.resetSeen = false;
        continue;
      }
      if (detail.kind === "reset") {
        this.resetSeen = true;
        this.openStop = null;
        this.episode += 1;
      }
      const group = `${detail.kind}|${detail.joint ?? ""}`;
      const stamp = clockOf(sentAt);
      const known = this.repeats.get(group);
      // a repeat joins its row (moved to the top) until a stop or a reset begins a new episode
      if (known && known.row.isConnected && known.episode === this.episode) {
        known.count += 1;
        known.row.dataset.count = String(known.count);
        known.row.querySelector(".count").textContent = ` ×${known.count}, ${known.first}–${stamp}`;
        this.events.prepend(known.row);
        continue;
      }
      const row = el(
        "li",
        { "data-testid": "event-row", "data-kind": detail.kind, "data-joint": detail.joint ?? "", "data-count": "1", "data-priority": detail.priority ?? "info" },
        [`${stamp ? `${stamp} ` : ""}${eventSentence(detail)}`, el("span", { class: "count" }, "")],
      );
      this.events.prepend(row);
      this.repeats.set(group, { row, count: 1, first: stamp, episode: this.episode });
      const routine = [...this.events.children].filter((li) => !li.classList.contains("stop"));
      for (const li of routine.slice(MAX_EVENTS)) li.remove();
    }
  }

  /** Chart markers for the stream's events (the list itself is `listDetails`'s). */
  logEvents(t, events) {
    const now = new Set(Array.isArray(events) ? events.map(String) : []);
    for (const event of now) {
      if (this.activeEvents.has(event)) continue;
      // one marker per kind of event every SAFETY_MARK_S: a limit brushed at every step
      // would otherwise bury the curves
      const kind = event.split(/[:( ]/)[0];
      if (!/e-stop|estop/i.test(event) && typeof t === "number" && !(t - (this.markedAt.get(kind) ?? -Infinity) < SAFETY_MARK_S)) {
        this.markedAt.set(kind, t);
        this.mark("safety", kind.replace(/_/g, " "), t);
      }
    }
    this.activeEvents = now;
  }

  /**
   * The badge: the safety state, or (the state ok or warning) the lost control screen in
   * words, amber while assistance holds or fades and red once it is gone: never a green "ok"
   * at 0 %.
   */
  setBadge(state, stale) {
    const known = vocabulary.safetyStates.includes(state);
    const lost = this.fallback?.link_loss === "lost" && !this.ended && (state === "ok" || state === "warning");
    const scale = this.lastFrame?.assistance_scale ?? this.fallback?.assistance_scale ?? 0;
    const mode = lost ? linkLossMode(scale) : "";
    const key = `${state}|${stale}|${mode}`;
    if (key === this.badgeKey) return;
    this.badgeKey = key;
    this.badge.dataset.state = state ?? "";
    this.badge.textContent = lost ? linkLossWords(mode) : (state ?? MISSING);
    const look = lost ? `linkloss-${mode}` : known ? state : "none";
    this.badge.className = `badge badge-${look}${stale ? " badge-stale" : ""}`;
    this.badge.title = stale ? "no live frame: last known state" : "live";
  }

  /** The state the badge shows (its text may be the link-loss words instead). */
  get badgeState() {
    return this.badge.dataset.state || null;
  }

  /**
   * The session's `live` block from the REST poll (its readouts are used while the stream is
   * stale; its safety state whenever its `tick` is newer than the state shown), and whether
   * the session has ended: then the readouts say so instead of the last loop state.
   */
  setFallback(live, ended = false) {
    this.fallback = live ?? null;
    this.ended = ended;
    this.changed = true;
    // a status newer than the frames shown (a stream that lags behind a backlog, a stop
    // from another screen or the hardware button) sets the badge; an older one never does
    const ordered = typeof live?.tick === "number";
    if (live?.safety_state != null && (ordered ? this.clock.take(live.tick) : this.stale)) {
      this.safety = live.safety_state;
      this.hold(this.safety, performance.now());
    }
    this.setBadge(this.stale ? this.safety : this.held.state, this.stale);
  }

  get stale() {
    return performance.now() - this.lastFrameAt > STALE_MS;
  }

  setText(id, value) {
    const node = byTestId(id, this.root);
    if (node.textContent !== value) node.textContent = value;
  }

  /** Write readouts and redraw charts; cheap when nothing changed. */
  render() {
    if (this.stale && this.ended) {
      this.setText("run-state", "ended");
      this.setBadge(this.badgeState, true);
    } else if (this.stale) {
      // the newest state heard (setFallback took the poll's unless it was read before)
      if (this.safety !== null && this.safety !== undefined) this.setBadge(this.safety, true);
      if (this.fallback) {
        this.setText("run-state", String(this.fallback.run_state ?? MISSING));
        this.setText("misses", String(this.fallback.misses ?? MISSING));
      }
    }
    const frame = this.lastFrame;
    if (this.changed && frame) {
      this.changed = false;
      this.setText("phase", formatNumber(frame.phase_pct, 3));
      this.setText("time", typeof frame.t === "number" ? frame.t.toFixed(1) : MISSING);
      if (frame.run_state) this.setText("run-state", String(frame.run_state));
      if (this.fallback && !this.stale) this.setText("misses", String(this.fallback.misses ?? MISSING));
      this.setText("cost-tracking", formatNumber(frame.cost?.tracking));
      this.setText("cost-torque", formatNumber(frame.cost?.torque));
      const values = frame.joints?.[this.jointSelect.value] ?? {};
      for (const [id, key] of Object.entries(READOUTS)) this.setText(id, formatNumber(values[key]));
      this.bedside.render();
    }
    if (this.group.following || this.modeChanged) {
      this.modeChanged = false;
      const [lo, hi] = this.group.window();
      this.setText(
        "chart-mode",
        this.group.following
          ? `live: last ${WINDOW_S} s`
          : `held: ${formatNumber(lo, 3)}–${formatNumber(hi, 3)} s · double-click a chart for live`,
      );
    }
    this.group.draw();
  }
}
