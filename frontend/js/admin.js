// The admin's screens: user accounts (add, disable, enable, reset password, role, sites), the
// sites (list, add), the user names under login attack (reported, never locked), the audit log
// (filter by user, session, action, what, since; account changes and reads of patient data are
// on it) and the sessions running now. A site's admin sees her sites' users, sites and audit
// rows only (the server scopes them); the attacks and running sessions are the global admin's.
// The account endpoints are backend/routes/users.py's, the sites backend/routes/sites.py's;
// the attacks, the log and the running sessions backend/routes/admin.py's.

import { el, showError } from "./dom.js";
import { MISSING } from "./format.js";

const ROLES = ["therapist", "researcher", "admin"];
const AUDIT_ACTIONS = [
  "read", "user_add", "user_role", "user_disable", "user_enable", "user_password",
  "password_change", "user_sites", "site_add", "login_attack", "estop", "sign_off",
  "discard_session",
];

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
      el("label", {}, ["Action", el("input", { name: "action", list: "audit-actions", "data-testid": "audit-action", placeholder: "estop, read, user_role…" })]),
      el("datalist", { id: "audit-actions" }, AUDIT_ACTIONS.map((a) => el("option", { value: a }))),
      el("label", {}, ["What", el("input", { name: "subject", "data-testid": "audit-subject", placeholder: "user anna, session 3" })]),
      el("label", {}, ["Since", el("input", { name: "since", type: "datetime-local", "data-testid": "audit-since" })]),
      el("button", { type: "submit", "data-testid": "audit-apply" }, "Filter"),
    ]);
    this.filters.addEventListener("submit", (event) => {
      event.preventDefault();
      this.guard(() => this.loadAudit());
    });
    this.audit = el("tbody", { "data-testid": "audit-rows" });
    this.running = el("tbody", { "data-testid": "running-sessions" });
    this.sites = el("tbody", { "data-testid": "admin-sites" });
    this.siteForm = el("form", { class: "row", "data-testid": "admin-site-form" }, [
      el("label", {}, ["Site name", el("input", { name: "name", required: true, maxlength: "64", pattern: "[A-Za-z0-9][A-Za-z0-9_.\\-]*", "data-testid": "admin-site-name", autocomplete: "off" })]),
      el("button", { type: "submit", "data-testid": "admin-site-submit" }, "Add site"),
    ]);
    this.siteForm.addEventListener("submit", (event) => {
      event.preventDefault();
      this.guard(async () => {
        const name = this.siteForm.name.value.trim();
        await this.api.post("/sites", { name });
        this.siteForm.reset();
        this.say(`Site ${name} added.`);
        await this.loadSites();
      });
    });
    this.attacks = el("ul", { class: "detail", "data-testid": "admin-login-attacks" });
    this.root.replaceChildren(
      this.error,
      this.status,
      el("h3", {}, "Logins under attack"),
      this.attacks,
      el("h3", {}, "Users"),
      form,
      el("div", { class: "scroll-x" }, el("table", { class: "table" }, [
        el("thead", {}, el("tr", {}, ["User", "Role", "Account", "Added", "Sites", "Actions"].map((h) => el("th", { scope: "col" }, h)))),
        this.users,
      ])),
      el("h3", {}, "Sites"),
      this.siteForm,
      el("table", { class: "table" }, [
        el("thead", {}, el("tr", {}, ["Site", "Members", "Patients"].map((h) => el("th", { scope: "col" }, h)))),
        this.sites,
      ]),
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

  /** @param {boolean} global the global admin (else a site's admin: her sites only) */
  async load(global = true) {
    this.build();
    this.siteForm.hidden = !global;
    const extra = global ? [this.loadAttacks(), this.loadRunning()] : [];
    await this.guard(() =>
      Promise.all([this.loadUsers(), this.loadSites(), this.loadAudit(), ...extra]),
    );
  }

  async loadUsers() {
    const [users, members] = await Promise.all([this.api.get("/users/accounts"), this.api.get("/users")]);
    const sites = new Map(members.map((u) => [u.id, u.sites || {}]));
    this.users.replaceChildren(...users.map((u) => this.userRow(u, sites.get(u.id) || {})));
  }

  async loadSites() {
    const sites = await this.api.get("/sites");
    this.sites.replaceChildren(
      ...sites.map((s) =>
        el("tr", { "data-testid": `admin-site-${s.name}` }, [
          el("th", { scope: "row" }, s.name),
          el("td", {}, String(s.members)),
          el("td", {}, String(s.patients)),
        ]),
      ),
    );
  }

  /** A user's sites as the input shows them: "ward-b, default:admin". */
  static sitesText(sites) {
    return Object.entries(sites).map(([name, role]) => (role === "member" ? name : `${name}:${role}`)).join(", ");
  }

  userRow(u, memberships = {}) {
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
    const sites = el("input", { value: AdminView.sitesText(memberships), "data-testid": `admin-sites-${u.username}`, "aria-label": `Sites of ${u.username} (name, or name:therapist, name:admin)` });
    const setSites = el("button", { type: "button", class: "secondary", "data-testid": `admin-set-sites-${u.username}` }, "Set sites");
    setSites.addEventListener("click", () =>
      this.guard(async () => {
        const body = sites.value.split(",").map((s) => s.trim()).filter(Boolean).map((entry) => {
          const [site, siteRole] = entry.split(":");
          return siteRole ? { site, role: siteRole } : site;
        });
        await this.api.request("PUT", `/users/${u.id}/sites`, { json: body });
        this.say(`Sites of ${u.username} set.`);
        await this.loadUsers();
      }),
    );
    return el("tr", { "data-testid": `admin-user-${u.username}` }, [
      el("th", { scope: "row" }, u.username),
      el("td", {}, role),
      el("td", { "data-testid": `admin-state-${u.username}` }, u.disabled ? "disabled" : "active"),
      el("td", {}, new Date(u.created_at).toLocaleDateString()),
      el("td", {}, el("div", { class: "row" }, [sites, setSites])),
      el("td", {}, el("div", { class: "row" }, [toggle, password, reset])),
    ]);
  }

  async loadAttacks() {
    const { under_attack: names } = await this.api.get("/admin/logins");
    this.attacks.replaceChildren(
      ...names.map((a) =>
        el("li", { "data-testid": `admin-attack-${a.username}` },
          `${a.username}: ${a.failures} failed logins in the last ${Math.max(1, Math.round(a.first_s_ago / 60))} min ` +
          `from ${a.addresses.length} address${a.addresses.length === 1 ? "" : "es"} (${a.addresses.slice(0, 3).join(", ")}` +
          `${a.addresses.length > 3 ? ", …" : ""}). Not locked: each failing address is held back on its own.`),
      ),
    );
    if (!names.length) this.attacks.append(el("li", {}, "No user name is under attack."));
  }

  async loadAudit() {
    const query = new URLSearchParams();
    for (const name of ["user", "session", "action", "subject"]) {
      const value = this.filters[name].value.trim();
      if (value) query.set(name, value);
    }
    const since = this.filters.since.value;
    if (since) query.set("since", new Date(since).toISOString());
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
          el("td", {}, s.live?.safety_state ?? MISSING),
          el("td", {}, s.therapist ?? MISSING),
        ]),
      ),
    );
    if (!rows.length) this.running.append(el("tr", {}, el("td", { colspan: "5" }, "No session is running.")));
  }
}
