// A patient's progress: one table row per session and two small charts (tracking error and
// robot torque at one joint, session after session), plus the last-vs-previous changes and
// the trends per week where the server has them.
//
// The backend's progress object is rendered generically: a session's metrics are looked up
// under `joints.<joint>` (the session store's shape), then `metrics`/`per_joint`, then at
// the top level; whatever is missing shows as "–" rather than breaking the view.

import { drawChart, formatNumber } from "./chart.js";
import { el } from "./dom.js";

const JOINT_ORDER = ["hip", "knee", "ankle"];

/** A session's value of `metric` at `joint`, or null. */
export function sessionMetric(session, joint, metric) {
  for (const holder of [session.joints, session.metrics, session.per_joint]) {
    const value = holder?.[joint]?.[metric];
    if (typeof value === "number") return value;
  }
  const flat = session[metric] ?? session.metrics?.[metric];
  return typeof flat === "number" ? flat : null;
}

/** Joints any session reports, hip → ankle. */
function jointsOf(sessions) {
  const found = new Set();
  for (const s of sessions) {
    for (const holder of [s.joints, s.metrics, s.per_joint]) {
      if (holder && typeof holder === "object") {
        for (const [key, value] of Object.entries(holder)) {
          if (value && typeof value === "object") found.add(key);
        }
      }
    }
  }
  const ordered = JOINT_ORDER.filter((j) => found.has(j));
  return ordered.length ? ordered.concat([...found].filter((j) => !ordered.includes(j))) : ["knee"];
}

/** Leaves of a nested object as [path, value] rows (for the "changes" table). */
function flatten(value, path = []) {
  if (value === null || typeof value !== "object") return [[path.join(" · "), value]];
  return Object.entries(value).flatMap(([key, child]) => flatten(child, [...path, key]));
}

/** "2026-01-04 10:00": a table of many sessions has no room for a long locale date. */
function shortDate(iso) {
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  const pad = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())} ${pad(d.getHours())}:${pad(d.getMinutes())}`;
}

function cell(value) {
  if (typeof value === "number") return formatNumber(value);
  if (value === null || value === undefined) return "–";
  return String(value);
}

/**
 * Fill `container` with the progress view.
 * @param {HTMLElement} container
 * @param {{patient?: unknown, sessions?: object[], changes?: object, last_vs_previous?: object}} progress
 */
export function renderProgress(container, progress) {
  container.replaceChildren();
  const sessions = Array.isArray(progress?.sessions) ? progress.sessions : [];
  if (!sessions.length) {
    container.append(el("p", { "data-testid": "progress-empty" }, "No session with recorded steps yet."));
    return;
  }
  const joints = jointsOf(sessions);
  const joint = joints.includes("knee") ? "knee" : joints[0];

  const head = el("tr", {}, [
    el("th", { scope: "col" }, "Session"),
    el("th", { scope: "col" }, "Started"),
    el("th", { scope: "col" }, "State"),
    el("th", { scope: "col" }, "Controller"),
    el("th", { scope: "col" }, "Steps"),
    ...joints.flatMap((j) => [
      el("th", { scope: "col" }, `${j} E_RMS (°)`),
      el("th", { scope: "col" }, `${j} τ robot RMS (N·m)`),
    ]),
  ]);
  const rows = sessions.map((s, index) =>
    el("tr", { "data-testid": `progress-row-${index}` }, [
      el("td", {}, cell(s.session_id ?? s.id)),
      el("td", {}, cell(s.started_at ? shortDate(s.started_at) : null)),
      el("td", {}, cell(s.state)),
      el("td", {}, cell(s.controller_kind ?? s.controller?.kind ?? s.controller)),
      el("td", {}, cell(s.steps)),
      ...joints.flatMap((j) => [
        el("td", {}, cell(sessionMetric(s, j, "e_rms_deg"))),
        el("td", {}, cell(sessionMetric(s, j, "tau_robot_rms_nm"))),
      ]),
    ]),
  );
  container.append(
    el("div", { class: "scroll-x" }, el("table", { class: "table", "data-testid": "progress-table" }, [
      el("thead", {}, head),
      el("tbody", {}, rows),
    ])),
  );

  const xs = sessions.map((_, i) => i + 1);
  const charts = [
    ["e_rms_deg", `${joint} tracking error E_RMS (°)`, "#0b61d8"],
    ["tau_robot_rms_nm", `${joint} robot torque RMS (N·m)`, "#c2410c"],
  ];
  const box = el("div", { class: "progress-charts" });
  container.append(box);
  for (const [metric, label, color] of charts) {
    const canvas = el("canvas", {
      class: "chart small",
      "data-testid": `progress-chart-${metric}`,
      role: "img",
      "aria-label": `${label}, per session`,
    });
    box.append(canvas);
    drawChart(canvas, {
      series: [{ label, color, xs, ys: sessions.map((s) => sessionMetric(s, joint, metric)), points: true }],
      xMin: 0.5,
      xMax: sessions.length + 0.5,
      xLabel: "session",
      minSpan: 0.1,
      xTickFormat: (x) => (Number.isInteger(x) ? String(x) : ""),
    });
  }

  const tables = [
    ["progress-changes", "Last session against the previous one", progress.changes ?? progress.last_vs_previous],
    ["progress-trends", "Trend per week (least-squares slope)", progress.trend_per_week],
  ];
  for (const [testid, title, data] of tables) {
    if (!data || typeof data !== "object") continue;
    // nulls: one session, or sessions within a day, have nothing to compare or fit yet
    const lines = flatten(data).filter(([path, value]) => path && value !== null && value !== undefined);
    if (!lines.length) continue;
    container.append(
      el("h4", {}, title),
      el("div", { class: "scroll-x" }, el("table", { class: "table", "data-testid": testid }, [
        el("tbody", {}, lines.map(([path, value]) => el("tr", {}, [el("th", { scope: "row" }, path), el("td", {}, cell(value))]))),
      ])),
    );
  }
}
