// Small DOM helpers shared by the dashboard modules.

/**
 * Create an element.
 * @param {string} tag
 * @param {Record<string, string | boolean | number | null | undefined>} [attrs] `false`/null: left out
 * @param {Node | string | (Node | string)[]} [children]
 * @returns {HTMLElement}
 */
export function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (value === false || value === null || value === undefined) continue;
    node.setAttribute(name, value === true ? "" : String(value));
  }
  node.append(...(Array.isArray(children) ? children : [children]));
  return node;
}

/** The element with this data-testid (every live value and control has one). */
export function byTestId(id, root = document) {
  const node = root.querySelector(`[data-testid="${id}"]`);
  if (!node) throw new Error(`no element with data-testid="${id}"`);
  return node;
}

/** Replace a <select>'s options, keeping the current choice when it still exists. */
export function fillSelect(select, values, preferred) {
  const current = select.value;
  select.replaceChildren(
    ...values.map(([value, label]) => el("option", { value: String(value) }, label ?? String(value))),
  );
  const wanted = [current, preferred].map((v) => (v === undefined || v === null ? "" : String(v)));
  for (const v of wanted) {
    if (v && values.some(([value]) => String(value) === v)) {
      select.value = v;
      return;
    }
  }
}

/** Show an error message (or clear it with null) in a message element. */
export function showError(node, error) {
  const text = error ? (error.message ?? String(error)) : "";
  node.textContent = text;
  node.hidden = !text;
}
