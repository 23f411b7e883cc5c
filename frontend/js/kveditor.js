// Rows of key/value inputs for controller parameters (researcher only).
//
// Values are read as JSON when they parse (90 → number, true → boolean, [1, 2] → list) and
// as text otherwise ("observer"), so the backend receives the types it validates.

import { el } from "./dom.js";

/** A value typed by a researcher, as JSON when it parses, else the text itself. */
export function parseValue(text) {
  const trimmed = text.trim();
  try {
    return JSON.parse(trimmed);
  } catch {
    return trimmed;
  }
}

export class KeyValueEditor {
  /**
   * @param {HTMLElement} container where the rows go
   * @param {HTMLButtonElement} addButton adds an empty row
   * @param {string} prefix data-testid prefix of the row inputs: `<prefix>-key-<n>`, `<prefix>-value-<n>`
   */
  constructor(container, addButton, prefix) {
    this.container = container;
    this.prefix = prefix;
    this.count = 0;
    addButton.addEventListener("click", () => this.addRow("", "").querySelector("input").focus());
  }

  /** Append one row; returns it. */
  addRow(key, value) {
    const n = this.count;
    this.count += 1;
    const keyInput = el("input", { "data-testid": `${this.prefix}-key-${n}`, "aria-label": "parameter name", placeholder: "name" });
    const valueInput = el("input", { "data-testid": `${this.prefix}-value-${n}`, "aria-label": "parameter value", placeholder: "value" });
    keyInput.value = key;
    valueInput.value = typeof value === "string" ? value : JSON.stringify(value);
    const remove = el("button", { type: "button", class: "secondary", "data-testid": `${this.prefix}-remove-${n}`, "aria-label": "remove parameter" }, "✕");
    const row = el("div", { class: "kv-row" }, [keyInput, valueInput, remove]);
    remove.addEventListener("click", () => row.remove());
    this.container.append(row);
    return row;
  }

  /** Replace every row by the entries of `values` (what `changed` compares against). */
  set(values) {
    this.container.replaceChildren();
    this.original = { ...(values ?? {}) };
    for (const [key, value] of Object.entries(this.original)) this.addRow(key, value);
  }

  /**
   * The rows that differ from what `set` showed (new names or new values): what to send, so
   * the audit trail records the changes a researcher made and nothing else.
   * @throws {Error} as `get`
   */
  changed() {
    const original = this.original ?? {};
    return Object.fromEntries(
      Object.entries(this.get()).filter(
        ([key, value]) => !(key in original) || JSON.stringify(original[key]) !== JSON.stringify(value),
      ),
    );
  }

  /**
   * The rows as an object; rows with an empty name and value are skipped.
   * @throws {Error} a row with a value but no name, or a name given twice
   */
  get() {
    const out = {};
    for (const row of this.container.querySelectorAll(".kv-row")) {
      const [keyInput, valueInput] = row.querySelectorAll("input");
      const key = keyInput.value.trim();
      if (!key && !valueInput.value.trim()) continue;
      if (!key) throw new Error(`parameter value "${valueInput.value}" has no name`);
      if (key in out) throw new Error(`parameter "${key}" is given twice`);
      if (!valueInput.value.trim()) throw new Error(`parameter "${key}" has no value`);
      out[key] = parseValue(valueInput.value);
    }
    return out;
  }
}
