// The live view of a running session: safety badge, phase, readouts, events, strip charts.
//
// Frames arrive at up to the loop rate; `onFrame` only stores them (and changes the safety
// badge at once, the one value that must never wait), and `render`, called once per
// animation frame, writes the readouts and redraws the charts. When no frame has arrived for
// `STALE_MS` the badge is greyed out and falls back to the state the REST poll reports, so a
// frozen stream never shows a reassuring "ok". The safety supervisor reports "warning" for
// the ticks a limit acted, often one frame at a time: the badge holds a state for `HOLD_MS`
// unless a worse one comes, so a warning is seen instead of flickering by in 20 ms.

import { byTestId, fillSelect, el } from "./dom.js";
import { formatNumber } from "./chart.js";
import { StripChart } from "./stripchart.js";

export const STALE_MS = 1500;
export const HOLD_MS = 1000;
const SAFETY_STATES = ["ok", "warning", "stopped", "estop"];
const MAX_EVENTS = 30;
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

export class LivePanel {
  constructor(root = document) {
    this.root = root;
    this.badge = byTestId("safety-state", root);
    this.events = byTestId("safety-events", root);
    this.jointSelect = byTestId("plot-joint", root);
    this.canvases = {
      angle: byTestId("plot-angle", root),
      torque: byTestId("plot-torque", root),
      stiffness: byTestId("plot-stiffness", root),
    };
    this.jointSelect.addEventListener("change", () => {
      for (const chart of Object.values(this.chartsOf(this.jointSelect.value))) chart.dirty = true;
      this.changed = true;
    });
    window.addEventListener("resize", () => {
      for (const charts of this.charts.values()) for (const c of Object.values(charts)) c.dirty = true;
    });
    this.reset();
  }

  /** Forget everything shown (another session was selected). */
  reset() {
    /** @type {Map<string, Record<string, StripChart>>} per joint */
    this.charts = new Map();
    this.joints = [];
    fillSelect(this.jointSelect, [], null);
    this.lastFrame = null;
    this.lastFrameAt = 0;
    this.activeEvents = new Set();
    this.events.replaceChildren();
    this.fallback = null;
    this.safety = null;
    this.held = { state: null, until: 0 };
    this.changed = true;
    this.setBadge(null, true);
    for (const canvas of Object.values(this.canvases)) {
      canvas.getContext("2d").clearRect(0, 0, canvas.width, canvas.height);
    }
  }

  chartsOf(joint) {
    let charts = this.charts.get(joint);
    if (!charts) {
      charts = Object.fromEntries(
        Object.entries(CHARTS).map(([name, spec]) => [name, new StripChart(this.canvases[name], spec)]),
      );
      this.charts.set(joint, charts);
    }
    return charts;
  }

  /** @param {{t?: number, phase_pct?: number, safety?: {state?: string, events?: string[]}, joints?: object}} frame */
  onFrame(frame) {
    this.lastFrame = frame;
    this.lastFrameAt = performance.now();
    this.changed = true;
    const state = frame.safety?.state ?? null;
    this.safety = state;
    const now = this.lastFrameAt;
    const rank = (s) => SAFETY_STATES.indexOf(s);
    if (now >= this.held.until || rank(state) >= rank(this.held.state)) {
      this.held = { state, until: now + HOLD_MS };
    }
    const shown = this.held.state;
    if (shown !== this.badge.textContent || this.badge.classList.contains("badge-stale")) this.setBadge(shown, false);
    this.logEvents(frame.t, frame.safety?.events);
    const joints = frame.joints && typeof frame.joints === "object" ? frame.joints : {};
    const names = Object.keys(joints);
    if (names.some((j) => !this.joints.includes(j))) {
      this.joints = [...new Set([...this.joints, ...names])];
      fillSelect(this.jointSelect, this.joints.map((j) => [j, j]), this.joints.includes("knee") ? "knee" : this.joints[0]);
    }
    if (typeof frame.t !== "number") return;
    for (const [joint, values] of Object.entries(joints)) {
      if (!values || typeof values !== "object") continue;
      for (const chart of Object.values(this.chartsOf(joint))) chart.push(frame.t, values);
    }
  }

  logEvents(t, events) {
    const now = new Set(Array.isArray(events) ? events.map(String) : []);
    for (const event of now) {
      if (this.activeEvents.has(event)) continue;
      const stamp = typeof t === "number" ? `t = ${t.toFixed(2)} s: ` : "";
      this.events.prepend(el("li", {}, stamp + event));
      while (this.events.children.length > MAX_EVENTS) this.events.lastElementChild.remove();
    }
    this.activeEvents = now;
  }

  setBadge(state, stale) {
    const known = SAFETY_STATES.includes(state);
    this.badge.textContent = state ?? "–";
    this.badge.className = `badge badge-${known ? state : "none"}${stale ? " badge-stale" : ""}`;
    this.badge.title = stale ? "no live frame: last known state" : "live";
  }

  /**
   * The session's `live` block from the REST poll (used while the stream is stale), and
   * whether the session has ended: then the readouts say so instead of the last loop state.
   */
  setFallback(live, ended = false) {
    this.fallback = live ?? null;
    this.ended = ended;
    this.changed = true;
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
      if (!this.badge.classList.contains("badge-stale")) this.setBadge(this.badge.textContent === "–" ? null : this.badge.textContent, true);
    } else if (this.stale) {
      const state = this.fallback?.safety_state ?? this.safety;
      if (state !== this.badge.textContent || !this.badge.classList.contains("badge-stale")) {
        if (state !== null && state !== undefined) this.setBadge(state, true);
      }
      if (this.fallback) {
        this.setText("run-state", String(this.fallback.run_state ?? "–"));
        this.setText("misses", String(this.fallback.misses ?? "–"));
      }
    }
    const frame = this.lastFrame;
    if (this.changed && frame) {
      this.changed = false;
      this.setText("phase", formatNumber(frame.phase_pct, 3));
      this.setText("time", typeof frame.t === "number" ? frame.t.toFixed(1) : "–");
      if (frame.run_state) this.setText("run-state", String(frame.run_state));
      if (this.fallback && !this.stale) this.setText("misses", String(this.fallback.misses ?? "–"));
      this.setText("cost-tracking", formatNumber(frame.cost?.tracking));
      const scale = frame.assistance_scale ?? this.fallback?.assistance_scale;
      this.setText("assistance", typeof scale === "number" ? formatNumber(100 * scale, 3) : "–");
      this.setText("cost-torque", formatNumber(frame.cost?.torque));
      const values = frame.joints?.[this.jointSelect.value] ?? {};
      for (const [id, key] of Object.entries(READOUTS)) this.setText(id, formatNumber(values[key]));
    }
    const charts = this.charts.get(this.jointSelect.value);
    if (charts) for (const chart of Object.values(charts)) chart.draw();
  }
}
