// A scrolling chart of the last few seconds of telemetry (default 10 s).
//
// Samples arrive faster than the screen refreshes (batches at 50 Hz of a 200 Hz loop), so
// `push` only stores them and marks the chart dirty; `draw` (called once per animation frame)
// redraws when something changed. Old samples are dropped by moving a start index and
// compacting now and then, so memory stays bounded over a long session.

import { drawChart, formatNumber } from "./chart.js";

export class StripChart {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {{series: {key: string, label: string, color: string, dash?: number[]}[],
   *          yLabel: string, windowS?: number, minSpan?: number}} options
   */
  constructor(canvas, { series, yLabel, windowS = 10, minSpan = 1 }) {
    this.canvas = canvas;
    this.series = series;
    this.yLabel = yLabel;
    this.windowS = windowS;
    this.minSpan = minSpan;
    this.clear();
  }

  clear() {
    /** @type {number[]} */
    this.xs = [];
    /** @type {Record<string, (number|null)[]>} */
    this.ys = Object.fromEntries(this.series.map((s) => [s.key, []]));
    this.start = 0;
    this.dirty = true;
  }

  /**
   * Store one sample. A time earlier than the last one (a new session, a restarted loop)
   * starts the chart afresh instead of drawing a line back in time.
   * @param {number} t seconds
   * @param {Record<string, number|null|undefined>} values by series key
   */
  push(t, values) {
    if (!Number.isFinite(t)) return;
    const last = this.xs.length ? this.xs[this.xs.length - 1] : -Infinity;
    if (t < last) this.clear();
    this.xs.push(t);
    for (const s of this.series) {
      const v = values[s.key];
      this.ys[s.key].push(typeof v === "number" && Number.isFinite(v) ? v : null);
    }
    const oldest = t - this.windowS;
    while (this.start < this.xs.length && this.xs[this.start] < oldest) this.start += 1;
    if (this.start > 2048 && this.start * 2 > this.xs.length) {
      this.xs.splice(0, this.start);
      for (const s of this.series) this.ys[s.key].splice(0, this.start);
      this.start = 0;
    }
    this.dirty = true;
  }

  /** Number of samples in the window (what a reader of the page can check). */
  get size() {
    return this.xs.length - this.start;
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    const newest = this.xs.length ? this.xs[this.xs.length - 1] : 0;
    drawChart(this.canvas, {
      series: this.series.map((s) => ({
        label: s.label,
        color: s.color,
        dash: s.dash,
        xs: this.xs,
        ys: this.ys[s.key],
        start: this.start,
      })),
      xMin: newest - this.windowS,
      xMax: newest,
      xLabel: "time (s)",
      yLabel: this.yLabel,
      minSpan: this.minSpan,
      xOrigin: newest,
      xTickFormat: (x) => formatNumber(x, 2),
    });
  }
}
