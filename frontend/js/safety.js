// What a safety stop means at the bedside, in a clinician's words and units.
//
// A stop holds the session at zero torque until someone has looked at the patient: the
// banner says what stopped it (joint, value, limit), that the robot gives no help, and what
// to do next. The server's `live.stop` and the frames' safety state are the sources; the
// words are the server's vocabulary (vocabulary.js), so every screen (banner, state line,
// event list) and the report say the same.

import { stateLabel, vocabulary } from "./vocabulary.js";

/** A stop in the vocabulary's short words, at its joint: "joint beyond its allowed range at the knee". */
export function stopWords(stop) {
  const words = (vocabulary.events[stop.kind]?.words ?? stop.kind).replace(/^stopped: /, "");
  return `${words}${stop.joint ? ` at the ${stop.joint}` : ""}`;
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
  if (live.safety_state === "estop") return `${stateLabel("estop")}: zero torque`;
  if (live.safety_state === "stopped") {
    // the pill says what in words; the banner beside it gives the numbers (one line each)
    return `${live.stop?.again ? "stopped again" : "stopped by safety"}${live.stop ? `: ${stopWords(live.stop)}` : ""}`;
  }
  if (session.state === "paused") return "paused: zero torque";
  return session.state;
}
