// Suggested assistance (issue 17): the settings the per-step optimum derives from the
// patient's estimated impedance, beside the settings in force, with an Apply button.
//
// Apply sends the suggestion's PATCH body to /sessions/{id}/controller, so the server's
// installation limits and stiffness-step rule still bound it (a refused change shows why).

import { byTestId, el, showError } from "./dom.js";
import { formatNumber } from "./format.js";
import { vocabulary } from "./vocabulary.js";

const JOINTS = ["hip", "knee", "ankle"];

function perJoint(value, i) {
  if (Array.isArray(value)) return value[i];
  return typeof value === "number" ? value : null;
}

export class SuggestionPanel {
  /**
   * @param {HTMLElement} root the panel (data-testid="suggestion-panel")
   * @param {{get: Function, patch: Function}} api
   * @param {(reply: object) => void} [onApplied] called with the controller the server put in force
   */
  constructor(root, api, onApplied = () => {}) {
    this.root = root;
    this.api = api;
    this.onApplied = onApplied;
    this.session = null;
    this.suggestion = null;
    this.table = byTestId("suggestion-table", root);
    this.status = byTestId("suggestion-status", root);
    this.error = byTestId("suggestion-error", root);
    this.fetchButton = byTestId("suggestion-fetch", root);
    this.applyButton = byTestId("suggestion-apply", root);
    this.fetchButton.addEventListener("click", () => this.fetch());
    this.applyButton.addEventListener("click", () => this.apply());
  }

  /** The session the panel is for (null: none); a different one clears the suggestion. */
  setSession(session) {
    if (this.session?.id !== session?.id) {
      this.suggestion = null;
      this.table.replaceChildren();
      this.status.textContent = "";
      showError(this.error, null);
    }
    this.session = session;
    this.root.hidden = !session;
    const st = session?.state;
    this.fetchButton.disabled = !session || st === "created";
    this.applyButton.disabled = !this.suggestion || !vocabulary.live.has(st) || st === "starting";
  }

  async fetch() {
    if (!this.session) return;
    showError(this.error, null);
    this.status.textContent = "Estimating…";
    try {
      this.suggestion = await this.api.get(`/sessions/${this.session.id}/suggestion`);
      this.render();
      this.status.textContent = `From the patient's last ${this.suggestion.estimated?.steps ?? "?"} estimated steps.`;
    } catch (err) {
      this.status.textContent = "";
      showError(this.error, err);
    }
    this.setSession(this.session);
  }

  render() {
    const s = this.suggestion;
    const inForce = s.in_force ?? {};
    const head = el("tr", {}, ["joint", "suggested K", "in force K", "suggested B", "in force B", "why"].map((h) => el("th", {}, h)));
    const rows = JOINTS.filter((j) => s.joints?.[j]).map((joint) => {
      const i = JOINTS.indexOf(joint);
      const j = s.joints[joint];
      return el("tr", { "data-testid": `suggestion-${joint}` }, [
        el("td", {}, joint),
        el("td", { "data-testid": `suggestion-${joint}-k` }, formatNumber(j.stiffness_nm_per_rad)),
        el("td", {}, formatNumber(perJoint(inForce.stiffness_nm_per_rad, i))),
        el("td", {}, formatNumber(j.damping_nms_per_rad)),
        el("td", {}, formatNumber(perJoint(inForce.damping_nms_per_rad, i))),
        el("td", { class: "wrap", "data-testid": `suggestion-${joint}-reason` }, j.reason),
      ]);
    });
    this.table.replaceChildren(el("thead", {}, head), el("tbody", {}, rows));
  }

  async apply() {
    if (!this.session || !this.suggestion) return;
    showError(this.error, null);
    try {
      // asked again now: while the session runs, what one live change may apply moves with
      // the loop's own stiffness (and a new estimated step may have changed the suggestion)
      if (vocabulary.live.has(this.session.state)) {
        this.suggestion = await this.api.get(`/sessions/${this.session.id}/suggestion`);
        this.render();
      }
      const reply = await this.api.patch(`/sessions/${this.session.id}/controller`, this.suggestion.apply);
      const note = this.suggestion.apply_note ? ` (${this.suggestion.apply_note})` : "";
      this.status.textContent = `Applied: ${JSON.stringify(reply.params?.stiffness_nm_per_rad)} N·m/rad${note}.`;
      this.onApplied(reply);
    } catch (err) {
      showError(this.error, err);
    }
  }
}
