// The end-of-session screen: what the session achieved (GET /api/sessions/{id}/summary), the
// therapist's notes and sign-off, and two sessions side by side (…/compare/{other}).
// Arrows say which way a figure moved and whether that is better, in words too: colour is
// never the only cue.

import { el } from "./dom.js";
import { MISSING, formatNumber } from "./format.js";
import { durationWords } from "./bedside.js";

/** What each figure is, its unit and whether lower is better (null: neither). */
export const FIGURES = [
  ["duration_s", "Duration", "", null, (v) => durationWords(v)],
  ["walking_time_s", "Walking time", "", null, (v) => durationWords(v)],
  ["steps", "Steps (both legs)", "", false],
  ["cadence_steps_per_min", "Cadence", "steps/min", false],
  ["distance_m", "Distance", "m", false],
  ["assistance_pct", "Mean assistance", "%", null],
  ["effort_pct", "Patient effort", "%", false],
];

/** "▲ 1.2 °, better" */
export function arrow(change, lowerIsBetter, unit = "") {
  if (change === null || change === undefined || !Number.isFinite(change)) return MISSING;
  if (Math.abs(change) < 1e-9) return "= no change";
  const up = change > 0;
  const sign = up ? "▲" : "▼";
  const magnitude = `${formatNumber(Math.abs(change), 2)}${unit ? ` ${unit}` : ""}`;
  if (lowerIsBetter === null) return `${sign} ${magnitude}`;
  const better = lowerIsBetter ? !up : up;
  return `${sign} ${magnitude}, ${better ? "better" : "worse"}`;
}

function value(v, unit, format) {
  if (v === null || v === undefined) return MISSING;
  if (format) return format(v);
  return `${formatNumber(v, 3)}${unit ? ` ${unit}` : ""}`;
}

/** The figure cards and the per-joint table of one summary. */
export function renderSummary(container, summary) {
  const o = summary.outcome ?? {};
  const before = summary.against_earlier ?? {};
  const cards = FIGURES.map(([key, label, unit, lowerBetter, format]) => {
    const cmp = before[key];
    const note = cmp && cmp.previous_mean !== null && cmp.previous_mean !== undefined
      ? `earlier ${value(cmp.previous_mean, unit, format)} · ${arrow(cmp.change, lowerBetter, unit)}`
      : before.sessions ? "" : "first session";
    return el("div", { class: "card", "data-testid": `summary-${key}` }, [
      el("span", { class: "label" }, label),
      el("span", { class: "value" }, value(o[key], unit, format)),
      el("span", { class: "note" }, note),
    ]);
  });
  const joints = Object.entries(o.joints ?? {});
  const rows = joints.map(([joint, j]) => {
    const cmp = before.joints?.[joint]?.e_rms_deg ?? {};
    return el("tr", { "data-testid": `summary-joint-${joint}` }, [
      el("th", { scope: "row" }, joint + (j.actuated ? "" : " (free)")),
      el("td", {}, value(j.e_rms_deg, "°")),
      el("td", {}, value(cmp.previous_mean, "°")),
      el("td", {}, arrow(cmp.change, true, "°")),
      el("td", {}, value(j.effort_pct, "%")),
      el("td", {}, value(j.robot_share_pct, "%")),
    ]);
  });
  const safety = (summary.safety ?? []).map((g) =>
    el("li", {}, `${g.words}${g.joint ? ` (${g.joint})` : ""}: ${g.count}×${g.stops ? ", the robot stopped" : ""}`),
  );
  container.replaceChildren(
    el("div", { class: "cards" }, cards),
    el("table", { class: "table", "data-testid": "summary-joints" }, [
      el("thead", {}, el("tr", {}, [
        el("th", { scope: "col" }, "Joint"),
        el("th", { scope: "col", title: "RMS distance from the normal pattern over the swing phase (lower is closer)" }, "Tracking error"),
        el("th", { scope: "col" }, `Earlier sessions (${before.sessions ?? 0})`),
        el("th", { scope: "col" }, "Change"),
        el("th", { scope: "col", title: "The patient's share of the joint torque" }, "Patient effort"),
        el("th", { scope: "col" }, "Robot share"),
      ])),
      el("tbody", {}, rows),
    ]),
    el("h4", {}, "Safety"),
    withoutAssistance(summary.without_assistance),
    safety.length ? el("ul", { class: "plain", "data-testid": "summary-safety" }, safety) : el("p", { "data-testid": "summary-safety" }, "No safety event."),
    el("h4", {}, "Settings"),
    el("ul", { class: "plain settings" }, (summary.settings ?? []).map((line) => el("li", {}, line))),
  );
}

/** "Without assistance: 1 min 40 s of 5 min (from 0:24 range of motion stop …)", or nothing. */
function withoutAssistance(info) {
  if (!info || !(info.seconds > 0)) return el("p", { "data-testid": "summary-unassisted" }, "The robot assisted throughout.");
  const spans = (info.spans ?? []).map((sp) => `${durationWords(sp.from_t_s)}: ${sp.words}${sp.joint ? ` (${sp.joint})` : ""}, ${durationWords(sp.seconds)}`);
  return el("p", { "data-testid": "summary-unassisted", class: info.ended_stopped ? "error" : "" }, [
    `Without assistance: ${durationWords(info.seconds)} of ${durationWords(info.of_seconds)}`,
    info.ended_stopped ? " — the session ended stopped by safety" : "",
    spans.length ? ` (from ${spans.slice(0, 4).join("; from ")}${spans.length > 4 ? "; …" : ""}).` : ".",
  ]);
}

/** Two summaries side by side, one row per figure and per joint's tracking error. */
export function renderComparison(container, [a, b]) {
  const row = (label, va, vb, unit, lowerBetter, format) =>
    el("tr", {}, [
      el("th", { scope: "row" }, label),
      el("td", {}, value(va, unit, format)),
      el("td", {}, value(vb, unit, format)),
      el("td", {}, typeof va === "number" && typeof vb === "number" ? arrow(va - vb, lowerBetter, unit) : MISSING),
    ]);
  const oa = a.outcome ?? {};
  const ob = b.outcome ?? {};
  const when = (s) => (s.outcome?.started_at ? new Date(s.outcome.started_at).toLocaleDateString() : "not started");
  const joints = [...new Set([...Object.keys(oa.joints ?? {}), ...Object.keys(ob.joints ?? {})])];
  container.replaceChildren(
    el("table", { class: "table", "data-testid": "compare-table" }, [
      el("thead", {}, el("tr", {}, [
        el("th", { scope: "col" }, ""),
        el("th", { scope: "col" }, `Session ${a.session_id} (${when(a)})`),
        el("th", { scope: "col" }, `Session ${b.session_id} (${when(b)})`),
        el("th", { scope: "col" }, "Difference"),
      ])),
      el("tbody", {}, [
        ...FIGURES.map(([key, label, unit, lowerBetter, format]) => row(label, oa[key], ob[key], unit, lowerBetter, format)),
        ...joints.map((j) => row(`${j} tracking error`, oa.joints?.[j]?.e_rms_deg, ob.joints?.[j]?.e_rms_deg, "°", true)),
        ...joints.map((j) => row(`${j} patient effort`, oa.joints?.[j]?.effort_pct, ob.joints?.[j]?.effort_pct, "%", false)),
      ]),
    ]),
  );
}
