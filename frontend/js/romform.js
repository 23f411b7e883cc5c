// The patient's range of motion in the session form: a low and a high angle per joint
// (clinical degrees), each bounded by the exoskeleton's mechanical range (the server's
// `bounds.rom_deg` in /api/presets, the walking range widened by the stop margin). A joint left
// empty keeps the walking range (its placeholder). The server checks the same bounds.

import { el } from "./dom.js";
import { formatNumber } from "./format.js";

export class RomForm {
  /** @param {HTMLElement} host the rows' container */
  constructor(host) {
    this.host = host;
    /** @type {Record<string, [number, number]>} */
    this.bounds = {};
  }

  /**
   * One row per joint the installation bounds.
   * @param {Record<string, [number, number]>} bounds the mechanical range per joint
   * @param {Record<string, [number, number]>} usual the walking range (the placeholders)
   */
  setBounds(bounds, usual) {
    this.bounds = bounds ?? {};
    this.host.replaceChildren(
      ...Object.entries(this.bounds).map(([joint, [lo, hi]]) => {
        const [uLo, uHi] = usual?.[joint] ?? [lo, hi];
        const input = (end, placeholder) =>
          el("input", {
            type: "number",
            step: "any",
            min: String(lo),
            max: String(hi),
            placeholder: formatNumber(placeholder),
            "data-testid": `rom-${joint}-${end}`,
            "aria-label": `${joint}, ${end === "low" ? "lowest" : "highest"} angle (°)`,
          });
        return el("div", { class: "rom-row", "data-joint": joint }, [
          el("span", { class: "rom-joint" }, joint),
          input("low", uLo),
          "to",
          input("high", uHi),
          el("small", { "data-testid": `rom-${joint}-bounds` }, `allowed ${formatNumber(lo)} – ${formatNumber(hi)} °`),
        ]);
      }),
    );
  }

  /** Fill the rows from a session's ROM (repeat the last session's settings). */
  set(rom) {
    for (const row of this.host.querySelectorAll(".rom-row")) {
      const range = rom?.[row.dataset.joint];
      const [low, high] = row.querySelectorAll("input");
      low.value = Array.isArray(range) ? String(range[0]) : "";
      high.value = Array.isArray(range) ? String(range[1]) : "";
    }
  }

  /**
   * The ROM to send: the joints whose low and high are both given; null for none.
   * @throws {Error} half a row, low above high, or beyond the mechanical range (in words)
   */
  value() {
    /** @type {Record<string, [number, number]>} */
    const out = {};
    for (const row of this.host.querySelectorAll(".rom-row")) {
      const joint = row.dataset.joint;
      const [lowInput, highInput] = row.querySelectorAll("input");
      const low = lowInput.value.trim();
      const high = highInput.value.trim();
      if (!low && !high) continue;
      if (!low || !high) throw new Error(`Range of motion of the ${joint}: give both the lowest and the highest angle, or neither.`);
      const range = [Number(low), Number(high)];
      const [lo, hi] = this.bounds[joint];
      if (!(range[0] < range[1])) throw new Error(`Range of motion of the ${joint}: the lowest angle must be below the highest.`);
      if (range[0] < lo || range[1] > hi) {
        throw new Error(`Range of motion of the ${joint}: allowed within ${formatNumber(lo)} – ${formatNumber(hi)} ° (the exoskeleton's mechanical range).`);
      }
      out[joint] = range;
    }
    return Object.keys(out).length ? out : null;
  }
}
