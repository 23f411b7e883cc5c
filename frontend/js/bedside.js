// What the therapist reads at the bedside, from the live frames: the patient's effort at each
// actuated joint (a gauge: the patient's share of the joint torque, the robot's the rest),
// steps, cadence, distance, walking time and the assistance level.
//
// * steps, walking time, cadence, distance and assistance are the server's own counters,
//   sent in every frame (`frame.figures`, sessions/live_figures.py) and in the live status:
//   every screen, a late one and a reloaded one included, shows the same numbers as the
//   end-of-session summary. Nothing here counts from the frames this screen happened to see.
//   The assistance shown is the level the joints get now (`assistance_now_pct`: 0 while
//   paused or stopped); the session's mean (`assistance_pct`) is the summary's;
// * effort: RMS of the patient's estimated torque over the last finished step(s), against
//   the RMS of the robot's: patient / (patient + robot). Averaged over EFFORT_STEPS steps so
//   the gauge moves with the patient, not with each frame.

import { byTestId, el } from "./dom.js";
import { MISSING, formatNumber } from "./format.js";
import { vocabulary } from "./vocabulary.js";

export const EFFORT_STEPS = 3;

/** "4 min 05 s" */
export function durationWords(seconds) {
  if (!Number.isFinite(seconds)) return MISSING;
  const s = Math.round(seconds);
  if (s >= 3600) return `${Math.floor(s / 3600)} h ${String(Math.floor((s % 3600) / 60)).padStart(2, "0")} min`;
  if (s >= 60) return `${Math.floor(s / 60)} min ${String(s % 60).padStart(2, "0")} s`;
  return `${s} s`;
}

export class Bedside {
  /** @param {HTMLElement} gaugeBox where the gauges go, one per actuated joint */
  constructor(gaugeBox, root = document) {
    this.box = gaugeBox;
    this.root = root;
    this.reset();
  }

  /** A new session: its actuated joints, speed (km/h) and stiffness ceiling (N·m/rad). */
  reset({ actuated = [], speedKmh = null, ceiling = vocabulary.stiffnessCeiling } = {}) {
    this.actuated = actuated;
    this.speedKmh = speedKmh;
    this.ceiling = ceiling > 0 ? ceiling : vocabulary.stiffnessCeiling;
    this.step = null;
    this.lastFrame = null;
    this.figures = null;
    /** per joint: sums of squares of the step in progress, and the finished steps' shares */
    this.acc = Object.fromEntries(actuated.map((j) => [j, { u: 0, r: 0, n: 0, shares: [] }]));
    this.changed = true;
    this.box.replaceChildren(
      ...actuated.map((joint) =>
        el("div", { class: "gauge", "data-testid": `effort-gauge-${joint}` }, [
          el("div", { class: "gauge-head" }, [
            el("span", { class: "gauge-joint" }, joint),
            el("span", { class: "gauge-words" }, [
              "patient ",
              el("b", { "data-testid": `effort-value-${joint}` }, MISSING),
              " % · robot ",
              el("b", { "data-testid": `robot-share-${joint}` }, MISSING),
              " %",
            ]),
          ]),
          el(
            "div",
            {
              class: "gauge-bar",
              role: "meter",
              "aria-label": `${joint}: the patient's share of the joint torque`,
              "aria-valuemin": "0",
              "aria-valuemax": "100",
              title: "Share of the joint torque the patient produced (estimated), the rest is the robot's, over the last steps",
            },
            [el("div", { class: "gauge-patient" }), el("div", { class: "gauge-robot" })],
          ),
        ]),
      ),
    );
    if (!actuated.length) this.box.append(el("p", { class: "detail" }, "No driven joint: no effort to show."));
  }

  /** @param {{t?: number, step?: number, joints?: Record<string, any>}} frame */
  onFrame(frame) {
    if (typeof frame.t !== "number") return;
    this.lastFrame = frame;
    if (frame.figures && typeof frame.figures === "object") this.figures = frame.figures;
    this.changed = true;
    const step = typeof frame.step === "number" ? frame.step : null;
    if (step !== null && this.step !== null && step !== this.step) {
      for (const a of Object.values(this.acc)) {
        if (a.n > 0 && a.u + a.r > 0) {
          const u = Math.sqrt(a.u / a.n);
          const r = Math.sqrt(a.r / a.n);
          a.shares.push((100 * u) / (u + r));
          if (a.shares.length > EFFORT_STEPS) a.shares.shift();
        }
        a.u = a.r = a.n = 0;
      }
    }
    this.step = step;
    for (const [joint, a] of Object.entries(this.acc)) {
      const j = frame.joints?.[joint];
      const u = j?.tau_user_est_nm;
      const r = j?.tau_robot_nm;
      if (typeof u === "number" && typeof r === "number" && Number.isFinite(u) && Number.isFinite(r)) {
        a.u += u * u;
        a.r += r * r;
        a.n += 1;
      }
    }
  }

  /** The patient's share at `joint`, %, or null before the first finished step. */
  effort(joint) {
    const shares = this.acc[joint]?.shares ?? [];
    return shares.length ? shares.reduce((s, v) => s + v, 0) / shares.length : null;
  }

  setText(id, text) {
    const node = byTestId(id, this.root);
    if (node.textContent !== text) node.textContent = text;
  }

  render() {
    if (!this.changed || !this.lastFrame) return;
    this.changed = false;
    const f = this.figures ?? {};
    const number = (v, digits) => (typeof v === "number" && Number.isFinite(v) ? formatNumber(v, digits) : MISSING);
    this.setText("steps", Number.isInteger(f.steps) ? String(f.steps) : MISSING);
    this.setText("walking-time", typeof f.walking_time_s === "number" ? durationWords(f.walking_time_s) : MISSING);
    this.setText("cadence", number(f.cadence_steps_per_min, 3));
    this.setText("distance", number(f.distance_m, 3));
    this.setText("assistance", number(f.assistance_now_pct, 2));
    for (const joint of this.actuated) {
      const effort = this.effort(joint);
      this.setText(`effort-value-${joint}`, effort === null ? MISSING : String(Math.round(effort)));
      this.setText(`robot-share-${joint}`, effort === null ? MISSING : String(100 - Math.round(effort)));
      const gauge = byTestId(`effort-gauge-${joint}`, this.box);
      const bar = gauge.querySelector(".gauge-bar");
      bar.setAttribute("aria-valuenow", effort === null ? "" : String(Math.round(effort)));
      bar.querySelector(".gauge-patient").style.width = `${effort ?? 0}%`;
      bar.querySelector(".gauge-robot").style.width = `${effort === null ? 0 : 100 - effort}%`;
    }
  }
}
