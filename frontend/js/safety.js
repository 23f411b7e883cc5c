// What a safety stop means at the bedside, in a clinician's words and units.
//
// A stop holds the session at zero torque until someone has looked at the patient: the
// banner says what stopped it (joint, value, limit), that the robot gives no help, and what
// to do next. The server's `live.stop` and the frames' safety state are the sources; the
// words are made here so every screen (banner, state line, event list) says the same.

import { formatNumber } from "./chart.js";

const RAD_TO_DEG = 180 / Math.PI;

/** @param {number | null | undefined} v @param {number} digits */
function num(v, digits = 3) {
  return typeof v === "number" && Number.isFinite(v) ? formatNumber(v, digits) : "?";
}

/**
 * One line on what stopped the session, e.g. "range of motion at the knee: 41.2° (limit 40°)".
 * @param {{kind: string, joint?: string|null, value?: number|null, limit?: number|null, message?: string}} stop
 */
export function stopCause(stop) {
  const at = stop.joint ? ` at the ${stop.joint}` : "";
  switch (stop.kind) {
    case "estop":
      return "E-STOP pressed";
    case "rom_stop":
      return `range of motion${at}: ${num(stop.value)}°, at its mechanical limit (the allowed range ends at ${num(stop.limit)}°)`;
    case "velocity_limit":
      return `joint speed${at}: ${num((stop.value ?? NaN) * RAD_TO_DEG)}°/s (limit ${num((stop.limit ?? NaN) * RAD_TO_DEG)}°/s)`;
    case "stale_measurement":
      return `no sensor reading for ${num(stop.value, 2)} control ticks (limit ${num(stop.limit, 2)})`;
    case "non_finite":
      return `invalid sensor reading${at}`;
    case "drive_fault":
      return `drive fault: ${stop.message ?? "see the event list"}`;
    case "connection_lost":
      return "connection to the drive lost";
    case "controller_error":
      return "the controller failed";
    default:
      return stop.message || stop.kind;
  }
}

/** What the therapist should do about a stop. */
export function stopAdvice(stop) {
  if (stop.kind === "estop") {
    return "The robot gives no help. Check every patient, then reset the e-stop; each session then waits, paused, until you press Resume.";
  }
  const check =
    stop.kind === "rom_stop" || stop.kind === "velocity_limit"
      ? `Check the patient${stop.joint ? `'s ${stop.joint}` : ""}, the straps and the alignment`
      : stop.kind === "drive_fault" || stop.kind === "connection_lost" || stop.kind === "stale_measurement"
        ? "Check the drive, its cables and the power"
        : "Check the patient and the set-up";
  return `The robot gives no help. ${check}, then press "Reset safety" (with a reason) and Resume: assistance ramps back in.`;
}

/** The session's state as the robot lives it: an e-stop or a stop outranks "running". */
export function robotState(session) {
  const live = session?.live ?? null;
  if (!live) return session?.state ?? null;
  if (live.safety_state === "estop") return "E-STOP: zero torque";
  if (live.safety_state === "stopped") return `stopped by safety${live.stop ? `: ${stopCause(live.stop)}` : ""}`;
  if (session.state === "paused") return "paused: zero torque";
  return session.state;
}
