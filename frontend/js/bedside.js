// What the therapist reads at the bedside, from the live frames: the patient's effort at each
// actuated joint (a gauge: the patient's share of the joint torque, the robot's the rest),
// steps, cadence, distance, walking time and the assistance level. The same definitions as
// the end-of-session summary (sessions/outcomes.py):
//
// * effort: RMS of the patient's estimated torque over the last finished step(s), against
//   the RMS of the robot's: patient / (patient + robot). Averaged over EFFORT_STEPS steps so
//   the gauge moves with the patient, not with each frame;
// * steps: both legs, two per gait cycle of the assisted leg (the frame's `step` counts
//   cycles); cadence: steps per minute of walking time (the loop's time); distance: the
//   treadmill's, speed × walking time;
// * assistance: the robot's stiffness as a share of the controller's ceiling
//   (stiffness_max_nm_per_rad; where it has none, the server's default ceiling, vocabulary.js).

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
    this.firstT = null;
    this.lastFrame = null;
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
    if (this.firstT === null) this.firstT = frame.t;
    this.lastFrame = frame;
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
    const frame = this.lastFrame;
    const cycles = typeof frame.step === "number" ? frame.step : 0;
    const walking = Math.max(0, frame.t - (this.firstT ?? frame.t));
    const steps = 2 * cycles;
    this.setText("steps", String(steps));
    this.setText("walking-time", durationWords(walking));
    this.setText("cadence", walking > 5 && cycles > 0 ? formatNumber((60 * steps) / walking, 3) : MISSING);
    this.setText("distance", Number.isFinite(this.speedKmh) ? formatNumber((this.speedKmh / 3.6) * walking, 3) : MISSING);
    const ks = this.actuated
      .map((j) => frame.joints?.[j]?.k_robot_nm_per_rad)
      .filter((k) => typeof k === "number" && Number.isFinite(k));
    const level = ks.length ? (100 * ks.reduce((s, k) => s + k, 0)) / ks.length / this.ceiling : null;
    this.setText("assistance", level === null ? MISSING : formatNumber(level, 2));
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
