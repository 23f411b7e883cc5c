// The admin's screens: user accounts (add, disable, enable, reset password, role), the audit
// log (filter by user, session, action) and the sessions running now. The account endpoints
// are backend/auth.py's and POST /api/users; the log and the running sessions backend/admin.py's.

import { el, showError } from "./dom.js";

const ROLES = ["therapist", "researcher", "admin"];

export class AdminView {
  /** @param {HTMLElement} root @param {import("./api.js").Api} api */
  constructor(root, api) {
    this.root = root;
    this.api = api;
    this.built = false;
  }

  build() {
    if (this.built) return;
    this.built = true;
    this.error = el("p", { class: "error", role: "alert", "data-testid": "admin-error", hidden: true });
    this.status = el("p", { class: "detail", role: "status", "data-testid": "admin-status" });
    this.users = el("tbody", { "data-testid": "admin-users" });
    const form = el("form", { class: "row", "data-testid": "admin-add-form" }, [
      el("label", {}, ["User name", el("input", { name: "username", required: true, maxlength: "64", "data-testid": "admin-add-username", autocomplete: "off" })]),
      el("label", {}, ["Role", el("select", { name: "role", "data-testid": "admin-add-role" }, ROLES.map((r) => el("option", { value: r }, r)))]),
      el("label", {}, ["Password (8 or more characters)", el("input", { name: "password", type: "password", required: true, minlength: "8", "data-testid": "admin-add-password", autocomplete: "new-password" })]),
      el("button", { type: "submit", "data-testid": "admin-add-submit" }, "Add user"),
    ]);
    form.addEventListener("submit", (event) => {
      event.preventDefault();
      this.guard(async () => {
        const body = { username: form.username.value.trim(), role: form.role.value, password: form.password.value };
        await this.api.post("/users", body);
        form.reset();
        this.say(`User ${body.username} added (${body.role}).`);
        await this.loadUsers();
      });
    });
    this.filters = el("form", { class: "row", "data-testid": "audit-filters" }, [
      el("label", {}, ["User", el("input", { name: "user", "data-testid": "audit-user" })]),
      el("label", {}, ["Session", el("input", { name: "session", type: "number", min: "1", "data-testid": "audit-session" })]),
      el("label", {}, ["Action", el("input", { name: "action", "data-testid": "audit-action", placeholder: "estop, start, sign_off…" })]),
      el("button", { type: "submit", "data-testid": "audit-apply" }, "Filter"),
    ]);
    this.filters.addEventListener("submit", (event) => {
      event.preventDefault();
      this.guard(() => this.loadAudit());
    });
    this.audit = el("tbody", { "data-testid": "audit-rows" });
    this.running = el("tbody", { "data-testid": "running-sessions" });
    this.root.replaceChildren(
      this.error,
      this.status,
      el("h3", {}, "Users"),
      form,
      el("div", { class: "scroll-x" }, el("table", { class: "table" }, [
        el("thead", {}, el("tr", {}, ["User", "Role", "Account", "Added", "Actions"].map((h) => el("th", { scope: "col" }, h)))),
        this.users,
      ])),
      el("div", { class: "admin-grid" }, [
        el("div", {}, [
          el("h3", {}, "Audit log"),
          this.filters,
          el("div", { class: "scroll-x" }, el("table", { class: "table" }, [
            el("thead", {}, el("tr", {}, ["When", "Who", "Action", "What", "Details"].map((h) => el("th", { scope: "col" }, h)))),
            this.audit,
          ])),
        ]),
        el("div", {}, [
          el("h3", {}, "Running sessions"),
          el("table", { class: "table" }, [
            el("thead", {}, el("tr", {}, ["Session", "Patient", "State", "Safety", "Therapist"].map((h) => el("th", { scope: "col" }, h)))),
            this.running,
          ]),
        ]),
      ]),
    );
  }

  say(text) {
    this.status.textContent = text;
  }

  async guard(action) {
    showError(this.error, null);
    try {
      await action();
    } catch (err) {
      if (!err?.handled) showError(this.error, err);
    }
  }

  async load() {
    this.build();
    await this.guard(() => Promise.all([this.loadUsers(), this.loadAudit(), this.loadRunning()]));
  }

  async loadUsers() {
    const users = await this.api.get("/users/accounts");
    this.users.replaceChildren(...users.map((u) => this.userRow(u)));
  }

  userRow(u) {
    const role = el("select", { "data-testid": `admin-role-${u.username}`, "aria-label": `Role of ${u.username}` }, ROLES.map((r) => el("option", { value: r }, r)));
    role.value = u.role;
    role.addEventListener("change", () =>
      this.guard(async () => {
        await this.api.request("PUT", `/users/${u.id}/role`, { json: { role: role.value } });
        this.say(`${u.username} is now ${role.value}.`);
        await this.loadUsers();
      }),
    );
    const toggle = el(
      "button",
      { type: "button", class: "secondary", "data-testid": `admin-${u.disabled ? "enable" : "disable"}-${u.username}` },
      u.disabled ? "Enable" : "Disable",
    );
    toggle.addEventListener("click", () =>
      this.guard(async () => {
        await this.api.post(`/users/${u.id}/${u.disabled ? "enable" : "disable"}`);
        this.say(`${u.username} ${u.disabled ? "enabled" : "disabled"}.`);
        await this.loadUsers();
      }),
    );
    const password = el("input", { type: "password", minlength: "8", placeholder: "new password", "data-testid": `admin-password-${u.username}`, "aria-label": `New password for ${u.username}`, autocomplete: "new-password" });
    const reset = el("button", { type: "button", class: "secondary", "data-testid": `admin-reset-${u.username}` }, "Set password");
    reset.addEventListener("click", () =>
      this.guard(async () => {
        await this.api.request("PUT", `/users/${u.id}/password`, { json: { password: password.value } });
        password.value = "";
        this.say(`Password of ${u.username} set: they log in again everywhere.`);
      }),
    );
    return el("tr", { "data-testid": `admin-user-${u.username}` }, [
      el("th", { scope: "row" }, u.username),
      el("td", {}, role),
      el("td", { "data-testid": `admin-state-${u.username}` }, u.disabled ? "disabled" : "active"),
      el("td", {}, new Date(u.created_at).toLocaleDateString()),
      el("td", {}, el("div", { class: "row" }, [toggle, password, reset])),
    ]);
  }

  async loadAudit() {
    const query = new URLSearchParams();
    for (const name of ["user", "session", "action"]) {
      const value = this.filters[name].value.trim();
      if (value) query.set(name, value);
    }
    const rows = await this.api.get(`/admin/audit?${query}`);
    this.audit.replaceChildren(
      ...rows.map((r) =>
        el("tr", {}, [
          el("td", {}, new Date(r.at).toLocaleString()),
          el("td", {}, r.actor),
          el("td", {}, r.action),
          el("td", {}, r.subject),
          el("td", { class: "wrap" }, JSON.stringify(r.details)),
        ]),
      ),
    );
    if (!rows.length) this.audit.append(el("tr", {}, el("td", { colspan: "5" }, "Nothing matches.")));
  }

  async loadRunning() {
    const rows = await this.api.get("/admin/sessions/running");
    this.running.replaceChildren(
      ...rows.map((s) =>
        el("tr", {}, [
          el("td", {}, `#${s.id}`),
          el("td", {}, s.patient_code),
          el("td", {}, s.state),
          el("td", {}, s.live?.safety_state ?? "–"),
          el("td", {}, s.therapist ?? "–"),
        ]),
      ),
    );
    if (!rows.length) this.running.append(el("tr", {}, el("td", { colspan: "5" }, "No session is running.")));
  }
}
