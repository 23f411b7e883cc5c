// A large jump of a live slider from the keyboard asks first. On a range input Home and End go
// to the ends and PageUp/PageDown move a tenth of the travel: one stray key would send α or β
// to its maximum while a patient walks. These keys are held back, the page says what the value
// would become, and only "Yes" moves the slider (and sends, through its input event); the arrow
// keys and dragging still act at once.

import { STEPS } from "./scale.js";

export const JUMP_KEYS = ["Home", "End", "PageUp", "PageDown"];
const PAGE = STEPS / 10;

/** Where a key would move a slider at `position` (0…STEPS), or null for a key that does not jump. */
export function jumpTarget(key, position) {
  if (key === "Home") return 0;
  if (key === "End") return STEPS;
  if (key === "PageUp") return Math.min(STEPS, position + PAGE);
  if (key === "PageDown") return Math.max(0, position - PAGE);
  return null;
}

/**
 * @param {HTMLInputElement} slider
 * @param {{box: HTMLElement, text: HTMLElement, yes: HTMLButtonElement, no: HTMLButtonElement}} ask the confirmation
 * @param {(position: number) => string} describe the question for a target position
 */
export function guardJumps(slider, ask, describe) {
  slider.addEventListener("keydown", (event) => {
    const target = jumpTarget(event.key, Number(slider.value));
    if (target === null) return;
    event.preventDefault();
    if (target === Number(slider.value)) return;
    ask.text.textContent = describe(target);
    ask.box.hidden = false;
    ask.yes.onclick = () => {
      ask.box.hidden = true;
      slider.value = String(target);
      slider.dispatchEvent(new Event("input", { bubbles: true }));
      slider.focus();
    };
    ask.no.onclick = () => {
      ask.box.hidden = true;
      slider.focus();
    };
    ask.yes.focus();
  });
}
