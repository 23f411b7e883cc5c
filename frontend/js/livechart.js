// Live charts on uPlot (vendored, frontend/vendor/uplot/): the whole session is kept, the view
// follows the last WINDOW_S seconds until the therapist zooms (drag across a chart), pauses or
// scrolls back; the cursor shows every series' value at that time (the legend), and markers
// show the pauses, guidance/effort changes, e-stops and safety events on every chart; a light
// band marks each stance phase (the frames' `gait_phase`), swing left clear. A chart with a
// `driverKey` (the stiffness chart) also marks, once per step, the cost term that moved the
// stiffness most often in that step and which way (▲ stiffer, ▼ softer).
//
// Frames come faster than the screen refreshes: `push` only appends, `draw` (once per
// animation frame) hands the arrays to uPlot when something changed. The three charts share
// one time window (`ChartGroup`), so a zoom or a scroll moves them together.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { MISSING, formatNumber } from "./format.js";

export const WINDOW_S = 10;
/** Frames kept per chart: an hour at 50 Hz; older ones are dropped in blocks. */
const MAX_POINTS = 180_000;

export const MARKER_STYLE = {
  pause: { color: "#57606a", dash: [4, 4], label: "paused" },
  resume: { color: "#1a7f37", dash: [4, 4], label: "resumed" },
  weights: { color: "#8250df", dash: [2, 3], label: "guidance/effort" },
  estop: { color: "#d1001f", dash: [], label: "E-STOP" },
  safety: { color: "#9a6700", dash: [1, 3], label: "safety" },
};

/**
 * The cost term that moved the stiffness and which way, as the frames' `k_driver` codes it:
 * the sign is the direction, 1 the tracking term, 2 the effort term (0: held).
 */
export const DRIVER_STYLE = {
  1: { color: "#0b61d8", glyph: "▲", label: "tracking: stiffer" },
  "-1": { color: "#0b61d8", glyph: "▼", label: "tracking: softer" },
  2: { color: "#8250df", glyph: "▲", label: "effort: stiffer" },
  "-2": { color: "#8250df", glyph: "▼", label: "effort: softer" },
};

/** The code that moved the stiffness most often in a step (its ticks counted per code). */
export function dominantDriver(counts) {
  let best = 0;
  let most = 0;
  for (const [code, n] of Object.entries(counts)) {
    if (n > most) [best, most] = [Number(code), n];
  }
  return best;
}

/**
 * A uPlot plugin whose ``paint(u, ctx, box)`` draws inside the plot area: clipped to it, in the
 * charts' label font, the canvas state restored after. ``box``: the area's left, top, width and
 * height and the x scale's lo and hi.
 */
function overlayPlugin(paint) {
  return {
    hooks: {
      draw: [
        (u) => {
          const { ctx } = u;
          const { left, top, width, height } = u.bbox;
          ctx.save();
          ctx.beginPath();
          ctx.rect(left, top, width, height);
          ctx.clip();
          ctx.font = `${Math.round(11 * devicePixelRatio)}px system-ui, sans-serif`;
          paint(u, ctx, { left, top, width, height, lo: u.scales.x.min, hi: u.scales.x.max });
          ctx.restore();
        },
      ],
    },
  };
}

/** A uPlot plugin drawing, once per step, the term that moved the stiffness (a chart's own). */
function driverPlugin(chart) {
  return overlayPlugin((u, ctx, { top, height, lo, hi }) => {
    let drawn = 0;
    for (const m of chart.driverMarks) {
      if (m.t < lo || m.t > hi) continue;
      const style = DRIVER_STYLE[dominantDriver(m.counts)];
      if (!style) continue;
      const x = Math.round(u.valToPos(m.t, "x", true));
      ctx.fillStyle = style.color;
      ctx.fillText(`${style.glyph} ${style.label}`, x + 2 * devicePixelRatio, top + height - 4 * devicePixelRatio);
      drawn += 1;
    }
    chart.root.dataset.driverMarks = String(drawn);
  });
}

/** A uPlot plugin drawing the group's markers as labelled vertical lines. */
function markerPlugin(group) {
  return overlayPlugin((u, ctx, { top, height, lo, hi }) => {
    // stance phases: a light band (the robot is transparent there), swing left clear
    ctx.fillStyle = "rgba(110, 119, 129, 0.10)";
    for (const [t0, t1] of group.stances) {
      const end = t1 ?? hi;
      if (end < lo || t0 > hi) continue;
      const x0 = u.valToPos(Math.max(t0, lo), "x", true);
      const x1 = u.valToPos(Math.min(end, hi), "x", true);
      ctx.fillRect(x0, top, Math.max(1, x1 - x0), height);
    }
    for (const m of group.markers) {
      if (m.t < lo || m.t > hi) continue;
      const style = MARKER_STYLE[m.kind] ?? MARKER_STYLE.safety;
      const x = Math.round(u.valToPos(m.t, "x", true));
      ctx.strokeStyle = style.color;
      ctx.fillStyle = style.color;
      ctx.lineWidth = (m.kind === "estop" ? 3 : 1.5) * devicePixelRatio;
      ctx.setLineDash(style.dash.map((d) => d * devicePixelRatio));
      ctx.beginPath();
      ctx.moveTo(x, top);
      ctx.lineTo(x, top + height);
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.fillText(m.label ?? style.label, x + 3 * devicePixelRatio, top + 12 * devicePixelRatio);
    }
  });
}

/** Charts that share a time window, a live/paused mode and the session's markers. */
export class ChartGroup {
  constructor({ onModeChange = () => {} } = {}) {
    /** @type {LiveChart[]} */
    this.charts = [];
    /** @type {{t: number, kind: string, label?: string}[]} */
    this.markers = [];
    /** @type {[number, number | null][]} stance phases [start, end] (end null: in stance now) */
    this.stances = [];
    this.following = true;
    /** [lo, hi] of the view when not following */
    this.view = null;
    this.onModeChange = onModeChange;
    this.syncing = false;
  }

  add(chart) {
    this.charts.push(chart);
    chart.group = this;
  }

  mark(t, kind, label) {
    if (!Number.isFinite(t)) return;
    this.markers.push({ t, kind, label });
    if (this.markers.length > 2000) this.markers.splice(0, this.markers.length - 2000);
    for (const c of this.charts) c.dirty = true;
  }

  /** The frame's gait phase ("stance" or "swing") at `t`: opens or closes a stance band. */
  gaitPhase(t, phase) {
    if (!Number.isFinite(t)) return;
    const open = this.stances.length && this.stances[this.stances.length - 1][1] === null;
    if (phase === "stance" && !open) this.stances.push([t, null]);
    else if (phase !== "stance" && open) this.stances[this.stances.length - 1][1] = t;
    if (this.stances.length > 4000) this.stances.splice(0, this.stances.length - 4000);
  }

  /** Newest time any chart holds. */
  get newest() {
    return Math.max(0, ...this.charts.map((c) => (c.xs.length ? c.xs[c.xs.length - 1] : 0)));
  }

  get oldest() {
    const firsts = this.charts.filter((c) => c.xs.length).map((c) => c.xs[0]);
    return firsts.length ? Math.min(...firsts) : 0;
  }

  /** Stop following: the view stays where it is (or at [lo, hi]). */
  hold(lo, hi) {
    const n = this.newest;
    this.view = lo === undefined ? [n - WINDOW_S, n] : [lo, hi];
    const was = this.following;
    this.following = false;
    for (const c of this.charts) c.dirty = true;
    if (was) this.onModeChange(false);
  }

  follow() {
    this.following = true;
    this.view = null;
    for (const c of this.charts) c.dirty = true;
    this.onModeChange(true);
  }

  /** The window [lo, hi] every chart shows now. */
  window() {
    if (this.following || !this.view) {
      const n = this.newest;
      return [n - WINDOW_S, n];
    }
    return this.view;
  }

  /** Scroll the held view so that it ends at `end` (s), keeping its width. */
  scrollTo(end) {
    const [lo, hi] = this.window();
    const width = hi - lo;
    this.hold(end - width, end);
  }

  reset() {
    this.markers = [];
    this.stances = [];
    for (const c of this.charts) c.clear();
    this.follow();
  }

  draw() {
    for (const c of this.charts) c.draw();
  }
}

export class LiveChart {
  /**
   * @param {HTMLElement} root where uPlot puts its canvas and legend
   * @param {{series: {key: string, label: string, color: string, dash?: number[]}[], yLabel: string, minSpan?: number}} spec
   */
  constructor(root, { series, yLabel, minSpan = 1, driverKey = null }) {
    this.root = root;
    /** the frames' key of the term that moved this chart's value (`k_driver`), or null */
    this.driverKey = driverKey;
    this.spec = series;
    this.yLabel = yLabel;
    this.minSpan = minSpan;
    this.group = null;
    this.plot = null;
    this.clear();
  }

  clear() {
    this.xs = [];
    this.ys = this.spec.map(() => []);
    /** @type {{step: number, t: number, counts: Record<string, number>}[]} one per step */
    this.driverMarks = [];
    this.dirty = true;
  }

  /** Stored samples (what a reader of the page can check). */
  get size() {
    return this.xs.length;
  }

  /** @param {number} t @param {Record<string, number|null|undefined>} values */
  push(t, values) {
    if (!Number.isFinite(t)) return;
    if (this.xs.length && t < this.xs[this.xs.length - 1]) this.clear(); // a restarted loop
    this.xs.push(t);
    this.spec.forEach((s, i) => {
      const v = values[s.key];
      this.ys[i].push(typeof v === "number" && Number.isFinite(v) ? v : null);
    });
    if (this.driverKey) this.countDriver(t, values);
    if (this.xs.length > MAX_POINTS) {
      const drop = this.xs.length - MAX_POINTS + 10_000;
      this.xs.splice(0, drop);
      for (const y of this.ys) y.splice(0, drop);
    }
    this.dirty = true;
  }

  /** Count the tick's driver into its step's marker (placed at the step's first tick). */
  countDriver(t, values) {
    const code = values[this.driverKey];
    const step = values.step;
    if (typeof step !== "number") return;
    let last = this.driverMarks[this.driverMarks.length - 1];
    if (!last || last.step !== step) {
      last = { step, t, counts: {} };
      this.driverMarks.push(last);
      if (this.driverMarks.length > 20_000) this.driverMarks.splice(0, 1000);
    }
    if (typeof code === "number" && code !== 0) last.counts[code] = (last.counts[code] ?? 0) + 1;
  }

  ensurePlot() {
    if (this.plot) return this.plot;
    const width = Math.max(this.root.clientWidth, 200);
    const height = Math.max(this.root.clientHeight - 34, 120);
    const group = this.group;
    const opts = {
      width,
      height,
      pxAlign: false,
      legend: { live: true },
      cursor: {
        sync: { key: "exotutor-live", setSeries: false },
        drag: { x: true, y: false, setScale: true },
        points: { size: 6 },
      },
      scales: {
        x: { time: false },
        y: {
          range: (_u, lo, hi) => {
            if (!Number.isFinite(lo) || !Number.isFinite(hi)) return [0, 1];
            if (hi - lo < this.minSpan) {
              const mid = (lo + hi) / 2;
              [lo, hi] = [mid - this.minSpan / 2, mid + this.minSpan / 2];
            }
            const pad = (hi - lo) * 0.08;
            return [lo - pad, hi + pad];
          },
        },
      },
      axes: [
        { label: "session time (s)", labelSize: 18, size: 36, font: "13px system-ui", labelFont: "13px system-ui" },
        {
          label: this.yLabel,
          labelSize: 18,
          size: 52,
          font: "13px system-ui",
          labelFont: "13px system-ui",
          values: (_u, ticks) => ticks.map((v) => formatNumber(v)),
        },
      ],
      series: [
        { label: "t (s)", value: (_u, v) => (v == null ? MISSING : v.toFixed(2)) },
        ...this.spec.map((s) => ({
          label: s.label,
          stroke: s.color,
          width: 2,
          dash: s.dash,
          spanGaps: false,
          value: (_u, v) => formatNumber(v),
        })),
      ],
      hooks: {
        // a drag across the chart zooms: the view holds there (a double click goes back to live)
        setSelect: [
          (u) => {
            if (u.select.width > 2 && group) {
              const lo = u.posToVal(u.select.left, "x");
              const hi = u.posToVal(u.select.left + u.select.width, "x");
              group.hold(lo, hi);
              u.setSelect({ left: 0, top: 0, width: 0, height: 0 }, false);
            }
          },
        ],
      },
      plugins: [...(group ? [markerPlugin(group)] : []), ...(this.driverKey ? [driverPlugin(this)] : [])],
    };
    // uPlot's own drag-zoom would set the scale of this chart alone; the group sets all three
    opts.cursor.drag.setScale = false;
    this.plot = new uPlot(opts, [[], ...this.spec.map(() => [])], this.root);
    this.plot.over.addEventListener("dblclick", () => group?.follow());
    return this.plot;
  }

  resize() {
    if (!this.plot) return;
    const width = Math.max(this.root.clientWidth, 200);
    const height = Math.max(this.root.clientHeight - 34, 120);
    this.plot.setSize({ width, height });
    this.dirty = true;
  }

  draw() {
    if (!this.dirty) return;
    if (this.root.offsetParent === null) return; // hidden: drawn when shown
    this.dirty = false;
    const plot = this.ensurePlot();
    const [lo, hi] = this.group ? this.group.window() : [this.xs[0] ?? 0, this.xs[this.xs.length - 1] ?? 1];
    plot.batch(() => {
      plot.setData([this.xs, ...this.ys], false);
      plot.setScale("x", { min: lo, max: hi > lo ? hi : lo + 1 });
    });
  }
}
