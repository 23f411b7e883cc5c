// The plan for the patient's next session (GET /api/patients/{id}/plan): each setting beside
// the last session's, with its reason; Accept fills the new-session form with the proposal
// and records the acceptance, Edit fills the form and records what the therapist changed when
// the session is created (POST .../plan/{plan_id}/decision).

import { byTestId, el } from "./dom.js";
import { formatNumber } from "./format.js";

const NAMES = {
  controller: "Help",
  alpha: "Guidance α",
  beta: "Effort β",
  stiffness_max_nm_per_rad: "Stiffness ceiling (N·m/rad)",
  speed_kmh: "Speed (km/h)",
  duration_s: "Duration (s)",
};

/** The form's inputs a plan setting fills (data-testid). */
export const FORM_INPUTS = {
  controller: "session-controller",
  alpha: "session-alpha",
  beta: "session-beta",
  stiffness_max_nm_per_rad: "session-ceiling",
  speed_kmh: "session-speed",
  duration_s: "session-duration",
};

const shown = (v) => (v === null || v === undefined ? "–" : typeof v === "number" ? formatNumber(v) : String(v));

export class PlanPanel {
  /**
   * @param {{get: Function, post: Function}} api
   * @param {(values: Record<string, unknown>) => void} fill fills the new-session form
   */
  constructor(api, fill, root = document) {
    this.api = api;
    this.fill = fill;
    this.root = root;
    this.panel = byTestId("plan-panel", root);
    this.table = byTestId("plan-table", root);
    this.status = byTestId("plan-status", root);
    this.rule = byTestId("plan-rule", root);
    this.plan = null;
    this.patientId = null;
    /** the plan being edited: recorded as changed when the session is created */
    this.editing = null;
    byTestId("plan-accept", root).addEventListener("click", () => this.accept());
    byTestId("plan-edit", root).addEventListener("click", () => this.edit());
  }

  async load(patientId) {
    this.patientId = patientId;
    this.plan = null;
    this.editing = null;
    this.status.textContent = "";
    this.panel.hidden = patientId === null;
    this.table.replaceChildren();
    if (patientId === null) return;
    const plan = await this.api.get(`/patients/${patientId}/plan`);
    if (this.patientId !== patientId) return;
    this.plan = plan;
    this.render();
  }

  render() {
    const plan = this.plan;
    const head = el("tr", {}, [el("th", {}, "Setting"), el("th", {}, "Last session"), el("th", {}, "Proposed"), el("th", {}, "Why")]);
    const rows = Object.entries(plan.settings).map(([name, s]) =>
      el("tr", { "data-testid": `plan-row-${name}`, "data-changed": String(s.value !== s.last && s.last !== null) }, [
        el("th", { scope: "row" }, NAMES[name] ?? name),
        el("td", { "data-testid": `plan-last-${name}` }, shown(s.last)),
        el("td", { "data-testid": `plan-value-${name}` }, shown(s.value)),
        el("td", { class: "detail" }, s.reason),
      ]),
    );
    this.table.replaceChildren(head, ...rows);
    this.rule.textContent = `Step rule: ${Object.entries(plan.step_rule).map(([k, v]) => `${NAMES[k] ?? k} ${v}`).join("; ")}.`;
    const decided = plan.status !== "proposed";
    byTestId("plan-accept", this.root).disabled = decided;
    byTestId("plan-edit", this.root).disabled = decided;
    if (decided) this.status.textContent = `Plan ${plan.id} was ${plan.status}${plan.decided_by ? ` by ${plan.decided_by}` : ""}.`;
  }

  values() {
    return Object.fromEntries(Object.entries(this.plan?.settings ?? {}).map(([k, s]) => [k, s.value]));
  }

  async accept() {
    if (!this.plan) return;
    this.fill(this.values());
    this.plan = await this.api.post(`/patients/${this.patientId}/plan/${this.plan.id}/decision`, { action: "accept" });
    this.editing = null;
    this.render();
    this.status.textContent = `Plan ${this.plan.id} accepted: the form is filled; check it, then create the session.`;
  }

  edit() {
    if (!this.plan) return;
    this.fill(this.values());
    this.editing = this.plan.id;
    this.status.textContent = `Plan ${this.plan.id} in the form: change what you need; what you change is recorded when the session is created.`;
  }

  /** The session was created with `settings`: record the edited plan as changed (or accepted). */
  async created(settings) {
    if (this.editing === null || !this.plan) return;
    const id = this.editing;
    this.editing = null;
    this.plan = await this.api.post(`/patients/${this.patientId}/plan/${id}/decision`, { action: "change", settings });
    this.render();
  }
}
