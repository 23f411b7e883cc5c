// Line charts drawn on a <canvas>: no library (the clinic machine reaches no CDN).
//
// `drawChart` draws axes, grid, labelled ticks, a legend and any number of line series; gaps
// (null or NaN) break a line instead of being drawn as zero. Both the live strip charts and
// the per-patient progress chart use it.

const FONT = "14px system-ui, sans-serif";
const GRID = "#d0d7de";
const AXIS = "#24292f";

/**
 * Round tick positions covering [lo, hi] (1, 2 or 5 times a power of ten apart).
 * @param {number} lo
 * @param {number} hi
 * @param {number} count wanted number of intervals (about)
 * @returns {number[]}
 */
export function niceTicks(lo, hi, count = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const power = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * power).find((s) => s >= raw) ?? 10 * power;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) {
    ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  }
  return ticks;
}

/** Short text for a tick or a readout: 3 significant digits, no exponent for usual values. */
export function formatNumber(value, digits = 3) {
  if (value === null || value === undefined || !Number.isFinite(value)) return "–";
  if (value === 0) return "0";
  const magnitude = Math.abs(value);
  if (magnitude >= 1e6 || magnitude < 1e-3) return value.toExponential(digits - 1);
  return String(Number(value.toPrecision(digits)));
}

/**
 * Size the canvas backing store to its CSS box times the device pixel ratio.
 * @returns {{ctx: CanvasRenderingContext2D, width: number, height: number}} CSS-pixel size
 */
function prepare(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const width = Math.max(canvas.clientWidth, 50);
  const height = Math.max(canvas.clientHeight, 50);
  if (canvas.width !== Math.round(width * ratio) || canvas.height !== Math.round(height * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, width, height);
  return { ctx, width, height };
}

/** Finite y range of every series inside [xMin, xMax]; null when nothing is finite. */
function yExtent(series, xMin, xMax) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const s of series) {
    for (let i = s.start ?? 0; i < s.xs.length; i += 1) {
      const x = s.xs[i];
      const y = s.ys[i];
      if (x < xMin || x > xMax || y === null || !Number.isFinite(y)) continue;
      if (y < lo) lo = y;
      if (y > hi) hi = y;
    }
  }
  return lo <= hi ? [lo, hi] : null;
}

/**
 * Draw line series on a canvas.
 * @param {HTMLCanvasElement} canvas
 * @param {{
 *   series: {label: string, color: string, dash?: number[], xs: number[], ys: (number|null)[], start?: number, points?: boolean}[],
 *   xMin: number, xMax: number, xLabel?: string, yLabel?: string, minSpan?: number,
 *   xOrigin?: number,
 * }} spec `start`: first index of a series to read (ring buffers); `minSpan`: the smallest y
 *   span shown, so a flat signal is not blown up into noise; `xOrigin`: x ticks are placed
 *   and labelled relative to it (a strip chart's "now" is 0 s)
 */
export function drawChart(canvas, spec) {
  const { ctx, width, height } = prepare(canvas);
  const { series, xMin, xMax, xLabel = "", yLabel = "", minSpan = 1e-6 } = spec;
  const xTickFormat = spec.xTickFormat ?? ((x) => formatNumber(x));
  const xOrigin = spec.xOrigin ?? 0;
  const left = 60;
  const right = 12;
  const top = 30;
  const bottom = 34;
  const plotW = width - left - right;
  const plotH = height - top - bottom;

  let extent = yExtent(series, xMin, xMax) ?? [0, 1];
  if (extent[1] - extent[0] < minSpan) {
    const mid = (extent[0] + extent[1]) / 2;
    extent = [mid - minSpan / 2, mid + minSpan / 2];
  }
  const pad = (extent[1] - extent[0]) * 0.08;
  const yMin = extent[0] - pad;
  const yMax = extent[1] + pad;
  const px = (x) => left + ((x - xMin) / (xMax - xMin || 1)) * plotW;
  const py = (y) => top + (1 - (y - yMin) / (yMax - yMin)) * plotH;

  ctx.font = FONT;
  ctx.lineWidth = 1;
  ctx.strokeStyle = GRID;
  ctx.fillStyle = AXIS;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const y of niceTicks(yMin, yMax, Math.max(2, Math.floor(plotH / 40)))) {
    ctx.beginPath();
    ctx.moveTo(left, py(y));
    ctx.lineTo(left + plotW, py(y));
    ctx.stroke();
    ctx.fillText(formatNumber(y), left - 6, py(y));
  }
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const tick of niceTicks(xMin - xOrigin, xMax - xOrigin, Math.max(2, Math.floor(plotW / 80)))) {
    const x = px(tick + xOrigin);
    ctx.beginPath();
    ctx.moveTo(x, top);
    ctx.lineTo(x, top + plotH);
    ctx.stroke();
    ctx.fillText(xTickFormat(tick), x, top + plotH + 4);
  }
  ctx.strokeStyle = AXIS;
  ctx.strokeRect(left, top, plotW, plotH);
  if (xLabel) {
    ctx.textAlign = "right";
    ctx.fillText(xLabel, left + plotW, top + plotH + 18);
  }
  if (yLabel) {
    ctx.textAlign = "left";
    ctx.textBaseline = "alphabetic";
    ctx.fillText(yLabel, 4, 16);
  }

  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, plotW, plotH);
  ctx.clip();
  for (const s of series) {
    ctx.strokeStyle = s.color;
    ctx.fillStyle = s.color;
    ctx.lineWidth = 2.5;
    ctx.setLineDash(s.dash ?? []);
    ctx.beginPath();
    let drawing = false;
    for (let i = s.start ?? 0; i < s.xs.length; i += 1) {
      const y = s.ys[i];
      if (y === null || !Number.isFinite(y)) {
        drawing = false;
        continue;
      }
      const X = px(s.xs[i]);
      const Y = py(y);
      if (drawing) ctx.lineTo(X, Y);
      else ctx.moveTo(X, Y);
      drawing = true;
      if (s.points) ctx.fillRect(X - 3, Y - 3, 6, 6);
    }
    ctx.stroke();
  }
  ctx.restore();
  ctx.setLineDash([]);

  // legend, top right, one entry per series
  ctx.textAlign = "left";
  ctx.textBaseline = "middle";
  let lx = left + plotW;
  for (const s of [...series].reverse()) {
    const w = ctx.measureText(s.label).width + 34;
    lx -= w;
    ctx.strokeStyle = s.color;
    ctx.lineWidth = 3;
    ctx.setLineDash(s.dash ?? []);
    ctx.beginPath();
    ctx.moveTo(lx, top - 12);
    ctx.lineTo(lx + 22, top - 12);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = AXIS;
    ctx.fillText(s.label, lx + 26, top - 12);
  }
}
