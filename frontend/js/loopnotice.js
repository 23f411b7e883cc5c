// The banner after a session's loop process died: the telemetry socket's end message carries
// the cause (its `cause`: kind `loop_died`, the signal or exit code, when the server noticed),
// and the banner says what happened and what to do in the vocabulary's words (the `loop_died`
// sentence and action of controller/runtime/alarms.py, loaded with /api/presets). It stays
// until someone acknowledges it: the session's screen has nothing else to show by then.

import { eventSentence, vocabulary } from "./vocabulary.js";

/** "12:03:41": a moment as a time of day on this screen's clock ("" for no valid moment). */
function timeOfDay(iso) {
  const moment = new Date(iso);
  if (Number.isNaN(moment.getTime())) return "";
  const two = (n) => String(n).padStart(2, "0");
  return `${two(moment.getHours())}:${two(moment.getMinutes())}:${two(moment.getSeconds())}`;
}

/**
 * The banner's text for a socket end message's cause; "" for a normal end (no cause), e.g.
 * "The control program of this session stopped unexpectedly (signal SIGKILL) at 12:03:41.
 * The joints are unpowered: support the patient's leg, then start a new session."
 * @param {{kind: string, cause?: string, at?: string} | null | undefined} cause
 */
export function loopNoticeText(cause) {
  if (!cause || typeof cause.kind !== "string") return "";
  const sentence = eventSentence({ kind: cause.kind, message: cause.cause });
  const first = sentence.charAt(0).toUpperCase() + sentence.slice(1);
  const at = timeOfDay(cause.at);
  const action = vocabulary.events[cause.kind]?.action ?? "";
  return `${first}${at ? ` at ${at}` : ""}.${action ? ` ${action}` : ""}`;
}

/** Show the banner (`data-testid="loop-notice"`) for this cause; nothing for a normal end. */
export function showLoopNotice(cause, root = document) {
  const banner = root.querySelector('[data-testid="loop-notice"]');
  const text = loopNoticeText(cause);
  if (!banner || !text) return;
  banner.querySelector('[data-testid="loop-notice-text"]').textContent = text;
  banner.querySelector('[data-testid="loop-notice-ok"]').onclick = () => {
    banner.hidden = true;
  };
  banner.hidden = false;
}
