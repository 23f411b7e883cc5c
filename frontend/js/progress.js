// A patient's progress, for a doctor: full width, sessions by date, one series per controller
// kind (an adaptive controller's sessions are not mixed with fixed ones), the tracking error
// of every joint the exoskeleton has with the band of a healthy person's stride-to-stride
// variability (GET /api/reference/normal), the patient's effort at the driven joints, and
// "last against previous" as a short table with arrows and units.

import uPlot from "../vendor/uplot/uPlot.esm.js";
import { MISSING, formatNumber } from "./format.js";
import { el } from "./dom.js";
import { arrow } from "./summary.js";
import { controllerName } from "./vocabulary.js";

const JOINT_ORDER = ["hip", "knee", "ankle"];
const KIND_COLORS = { mpc: "#0b61d8", optimal: "#1a7f37", fixed: "#c2410c", transparent: "#57606a", oscillator: "#8250df" };
const DAY_S = 86_400;

/** A session's value of `metric` at `joint`, or null. */
export function sessionMetric(session, joint, metric) {
  const value = session.joints?.[joint]?.[metric];
  return typeof value === "number" && Number.isFinite(value) ? value : null;
}

/** The patient's share of the joint torque in a session, %, or null: the server's figure
 * (sessions/progress.py summarize_series, the same function Compare and the report use). */
export function effortOf(session, joint) {
  return sessionMetric(session, joint, "effort_pct");
}

function jointsOf(sessions) {
  const found = new Set(sessions.flatMap((s) => Object.keys(s.joints ?? {})));
  return JOINT_ORDER.filter((j) => found.has(j));
}

function shortDate(iso) {
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString(undefined, { year: "numeric", month: "short", day: "numeric", hour: "2-digit", minute: "2-digit" });
}

function cell(value, unit = "") {
  if (typeof value === "number") return `${formatNumber(value)}${unit ? ` ${unit}` : ""}`;
  if (value === null || value === undefined) return MISSING;
  return String(value);
}

/** A band [0, band] drawn under the series: a healthy person's variability. */
function bandPlugin(band) {
  return {
    hooks: {
      drawClear: [
        (u) => {
          if (!Number.isFinite(band)) return;
          const { ctx } = u;
          const { left, width } = u.bbox;
          const y0 = u.valToPos(0, "y", true);
          const y1 = u.valToPos(band, "y", true);
          ctx.save();
          ctx.fillStyle = "rgba(26, 127, 55, 0.12)";
          ctx.fillRect(left, Math.min(y0, y1), width, Math.abs(y0 - y1));
          ctx.restore();
        },
      ],
    },
  };
}

/** One date chart: a series per controller kind over the sessions' start times. */
function dateChart(box, sessions, pick, { yLabel, band = null, width }) {
  const dated = sessions.filter((s) => s.started_at);
  const xs = dated.map((s) => new Date(s.started_at).getTime() / 1000);
  const kinds = [...new Set(dated.map((s) => s.controller_kind))];
  const data = [xs, ...kinds.map((k) => dated.map((s) => (s.controller_kind === k ? pick(s) : null)))];
  const lo = Math.min(...xs);
  const hi = Math.max(...xs);
  const pad = Math.max(DAY_S / 2, (hi - lo) / 12);
  const opts = {
    width,
    height: 220,
    legend: { live: true },
    cursor: { drag: { x: true, y: false } },
    scales: {
      x: { time: true, range: () => [lo - pad, hi + pad] },
      y: { range: (_u, a, b) => [0, Math.max(b ?? 1, band ?? 0) * 1.15 || 1] },
    },
    axes: [
      { font: "13px system-ui" },
      { label: yLabel, labelSize: 18, size: 50, font: "13px system-ui", labelFont: "13px system-ui", values: (_u, t) => t.map((v) => formatNumber(v)) },
    ],
    series: [
      { label: "session" },
      ...kinds.map((k) => ({
        label: controllerName(k),
        stroke: KIND_COLORS[k] ?? "#24292f",
        width: 2,
        spanGaps: true,
        points: { show: true, size: 8, fill: KIND_COLORS[k] ?? "#24292f" },
        value: (_u, v) => formatNumber(v),
      })),
    ],
    plugins: band === null ? [] : [bandPlugin(band)],
  };
  return new uPlot(opts, data, box);
}

const CHANGE_METRICS = [
  ["e_rms_deg", "Tracking error", "°", true],
  ["effort_pct", "Patient effort", "%", false],
  ["tau_robot_rms_nm", "Robot torque (RMS)", "N·m", null],
  ["robot_stiffness_nm_per_rad", "Robot stiffness", "N·m/rad", null],
];

/**
 * Fill `container` with the progress view.
 * @param {HTMLElement} container
 * @param {object} progress GET /api/patients/{id}/progress
 * @param {{joints?: Record<string, {e_rms_deg: number}>} | null} normal GET /api/reference/normal
 * @param {string[]} actuated joints the patient's sessions drive
 */
export function renderProgress(container, progress, normal = null, actuated = []) {
  container.replaceChildren();
  const sessions = Array.isArray(progress?.sessions) ? progress.sessions : [];
  if (!sessions.length) {
    container.append(el("p", { "data-testid": "progress-empty" }, "No session with recorded steps yet."));
    return;
  }
  const joints = jointsOf(sessions);
  const driven = actuated.length ? joints.filter((j) => actuated.includes(j)) : joints.filter((j) => sessions.some((s) => effortOf(s, j) !== null));
  const width = Math.max(280, Math.floor((container.clientWidth || 1000) / 2) - 24);

  const grid = el("div", { class: "progress-grid", "data-testid": "progress-chart-e_rms_deg" });
  container.append(grid);
  for (const joint of joints) {
    const band = normal?.joints?.[joint]?.e_rms_deg ?? null;
    const box = el("figure", { class: "progress-chart", "data-testid": `progress-chart-e_rms_deg-${joint}` }, [
      el("figcaption", {}, `${joint[0].toUpperCase()}${joint.slice(1)}: tracking error (°)` + (band ? " · green: a healthy person's variability" : "")),
    ]);
    grid.append(box);
    dateChart(box, sessions, (s) => sessionMetric(s, joint, "e_rms_deg"), { yLabel: "°", band, width });
  }
  for (const joint of driven) {
    const box = el("figure", { class: "progress-chart", "data-testid": `progress-chart-effort-${joint}` }, [
      el("figcaption", {}, `${joint[0].toUpperCase()}${joint.slice(1)}: patient effort (share of the joint torque, %)`),
    ]);
    grid.append(box);
    dateChart(box, sessions, (s) => effortOf(s, joint), { yLabel: "%", width });
  }

  // last against previous: a short table
  const lvp = progress.last_vs_previous ?? {};
  if (lvp.last_session_id && lvp.previous_session_id) {
    const last = sessions.find((s) => s.session_id === lvp.last_session_id);
    const prev = sessions.find((s) => s.session_id === lvp.previous_session_id);
    const rows = [];
    for (const [metric, label, unit, lowerBetter] of CHANGE_METRICS) {
      for (const joint of metric === "e_rms_deg" ? joints : driven) {
        const a = metric === "effort_pct" ? effortOf(last, joint) : sessionMetric(last, joint, metric);
        const b = metric === "effort_pct" ? effortOf(prev, joint) : sessionMetric(prev, joint, metric);
        if (a === null || b === null) continue;
        rows.push(el("tr", {}, [
          el("th", { scope: "row" }, `${label}, ${joint}`),
          el("td", {}, cell(b, unit)),
          el("td", {}, cell(a, unit)),
          el("td", {}, arrow(a - b, lowerBetter, unit)),
        ]));
      }
    }
    container.append(
      el("h3", {}, `Last session (${lvp.last_session_id}) against the previous one (${lvp.previous_session_id})`),
      el("table", { class: "table compact", "data-testid": "progress-changes" }, [
        el("thead", {}, el("tr", {}, ["", "Previous", "Last", "Change"].map((h) => el("th", { scope: "col" }, h)))),
        el("tbody", {}, rows),
      ]),
    );
  }

  const head = el("tr", {}, [
    el("th", { scope: "col" }, "Session"),
    el("th", { scope: "col" }, "Date"),
    el("th", { scope: "col" }, "Help"),
    el("th", { scope: "col" }, "Steps"),
    ...joints.map((j) => el("th", { scope: "col" }, `${j} tracking error (°)`)),
    ...driven.map((j) => el("th", { scope: "col" }, `${j} patient effort (%)`)),
  ]);
  const rows = sessions.map((s, index) =>
    el("tr", { "data-testid": `progress-row-${index}` }, [
      el("td", {}, cell(s.session_id)),
      el("td", {}, s.started_at ? shortDate(s.started_at) : MISSING),
      el("td", {}, controllerName(s.controller_kind)),
      el("td", {}, cell(typeof s.steps === "number" ? 2 * s.steps : null)),
      ...joints.map((j) => el("td", {}, cell(sessionMetric(s, j, "e_rms_deg")))),
      ...driven.map((j) => el("td", {}, cell(effortOf(s, j)))),
    ]),
  );
  container.append(
    el("h3", {}, "Every session"),
    el("div", { class: "scroll-x" }, el("table", { class: "table", "data-testid": "progress-table" }, [
      el("thead", {}, head),
      el("tbody", {}, rows),
    ])),
  );
}
