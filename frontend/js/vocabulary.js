// The server's words and limits, loaded once with /api/presets (its `vocabulary` and `limits`):
// the safety states in order of severity and their labels, each event kind's priority, words
// and sentence (controller/runtime/alarms.py), the session states (sessions/state.py), each
// controller's clinical name (controller/control/names.py), the
// stiffness that counts as 100 % assistance and the re-arm ramp's duration. The dashboard
// keeps no copy of them, so the screen, the 3D view and the report say the same.

import { formatNumber } from "./format.js";

export const vocabulary = {
  /** @type {string[]} least to most severe */
  safetyStates: [],
  /** @type {Record<string, string>} */
  stateLabels: {},
  /** @type {Record<string, {priority: string|null, words: string, sentence: string, scale: number, digits: number}>} */
  events: {},
  /** @type {Set<string>} kinds that stop the robot (zero torque until a reset) */
  stopKinds: new Set(),
  /** @type {Record<string, string>} the badge's words for a lost control screen ("fading", "off") */
  linkLossBadge: {},
  /** @type {Set<string>} states with a loop: the telemetry socket opens and Stop works */
  live: new Set(),
  /** @type {Set<string>} ended states */
  terminal: new Set(),
  /** @type {number | null} N·m/rad, where a controller has no ceiling of its own */
  stiffnessCeiling: null,
  /** @type {number | null} s */
  rearmRampS: null,
  /** @type {Record<string, string>} controller kind → its one clinical name */
  controllerNames: {},
};

/** The same set, holding `items` (modules keep a reference to it). */
function refill(set, items) {
  set.clear();
  for (const item of items ?? []) set.add(item);
}

/** Take the server's vocabulary and limits (the `vocabulary` and `limits` of /api/presets). */
export function setVocabulary(words, limits) {
  vocabulary.safetyStates = words?.safety_states ?? [];
  vocabulary.stateLabels = words?.safety_state_labels ?? {};
  vocabulary.events = words?.events ?? {};
  refill(vocabulary.stopKinds, words?.stop_kinds);
  vocabulary.linkLossBadge = words?.link_loss_badge ?? {};
  refill(vocabulary.live, words?.live_states);
  refill(vocabulary.terminal, words?.terminal_states);
  vocabulary.stiffnessCeiling = limits?.stiffness_ceiling_nm_per_rad ?? null;
  vocabulary.rearmRampS = limits?.rearm_ramp_s ?? null;
  vocabulary.controllerNames = words?.controller_names ?? {};
}

/** A controller kind's clinical name ("assist-as-needed (MPC)"), the kind for one the server did not name. */
export function controllerName(kind) {
  return vocabulary.controllerNames[kind] ?? kind;
}

/** A safety state's label ("E-STOP"), the state itself for one the server did not name. */
export function stateLabel(state) {
  return vocabulary.stateLabels[state] ?? state;
}

/**
 * An event's sentence, its numbers in clinical units (the kind's scale and digits), e.g.
 * "joint speed at the knee: 602°/s (limit 573°/s)"; its message, else its kind, for a kind
 * the vocabulary does not know.
 * @param {{kind: string, joint?: string|null, value?: number|null, limit?: number|null, message?: string}} event
 */
export function eventSentence(event) {
  const entry = vocabulary.events[event.kind];
  if (!entry) return event.message || event.kind;
  const scaled = (v) => (typeof v === "number" ? v * entry.scale : null);
  const parts = {
    at: event.joint ? ` at the ${event.joint}` : "",
    value: formatNumber(scaled(event.value), entry.digits),
    limit: formatNumber(scaled(event.limit), entry.digits),
    message: event.message || "see the event list",
  };
  return entry.sentence.replace(/\{(\w+)\}/g, (_, key) => parts[key] ?? "");
}

/** How long assistance takes to ramp back in at a Resume, as the messages say it ("over … s"). */
export function rampWords() {
  return `over ${formatNumber(vocabulary.rearmRampS)} s`;
}

/** The badge's words while no controlling screen answers: "fading" (assistance ramps down) or "off". */
export function linkLossWords(mode) {
  return vocabulary.linkLossBadge[mode] ?? `${vocabulary.events.link_loss?.words ?? "link lost"}`;
}

/** Which link-loss words an assistance share (0–1) calls for: whole, ramping down, or gone. */
export function linkLossMode(scale) {
  const share = typeof scale === "number" ? scale : 0;
  return share >= 1 ? "held" : share > 0 ? "fading" : "off";
}
