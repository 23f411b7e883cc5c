// exotutor dashboard: wires the REST client, the telemetry socket and the views together.
//
// Plain ES modules, no build step and no network fetch beyond our own backend (the clinic
// machine reaches no CDN). Every control and live value carries a data-testid, which the
// browser test (tests/frontend/test_dashboard_browser.py) drives.
//
// The E-STOP button is always on screen, also on the login form, and the Escape key presses
// it from anywhere on the page: a stray Escape costs a restart of the session, a missed stop
// could cost an injury. It goes out on the live socket (fastest) and on REST (the reply
// confirms the latch); if neither reaches the server the page says so and asks for the
// hardware stop.

import { Api, ApiError } from "./js/api.js";
import { byTestId, fillSelect, showError } from "./js/dom.js";
import { MISSING, formatNumber } from "./js/format.js";
import { KeyValueEditor } from "./js/kveditor.js";
import { LivePanel } from "./js/live.js";
import { renderProgress } from "./js/progress.js";
import { renderComparison, renderSummary } from "./js/summary.js";
import { AdminView } from "./js/admin.js";
import { STEPS, sliderScale } from "./js/scale.js";
import { SuggestionPanel } from "./js/suggestion.js";
import { FORM_INPUTS, PlanPanel } from "./js/plan.js";
import { TelemetryClient, telemetryUrl } from "./js/telemetry.js";
import { robotState, stopAdvice } from "./js/safety.js";
import { controllerName, eventSentence, linkLossMode, linkLossWords, rampWords, setVocabulary, vocabulary } from "./js/vocabulary.js";
import { LegView } from "./js/legview.js";
import { showLoopNotice } from "./js/loopnotice.js";
import { watchStore } from "./js/storenotice.js";
import { RomForm } from "./js/romform.js";
import { guardJumps } from "./js/jumpguard.js";
import { ReplayPanel } from "./js/replay.js";

const TOKEN_KEY = "exotutor.token";
/** The session this screen controls (kept across a reload: the screen takes it up again). */
const CONTROLLING_KEY = "exotutor.controlling";
/** This screen's name for the server (a reload keeps it; another device has its own). */
const DEVICE_KEY = "exotutor.device";

function deviceId() {
  let id = sessionStorage.getItem(DEVICE_KEY);
  if (!id) {
    const bytes = crypto.getRandomValues(new Uint8Array(8));
    id = `screen-${[...bytes].map((b) => b.toString(16).padStart(2, "0")).join("")}`;
    sessionStorage.setItem(DEVICE_KEY, id);
  }
  return id;
}
const DEVICE = deviceId();
/** Ended states, and states with a loop (the telemetry socket opens and Stop works). */
const TERMINAL = vocabulary.terminal;
const LIVE = vocabulary.live;
const POLL_MS = 1000;
/** Controllers with the α/β cost weights, where /api/presets has no controller_defaults. */
const WEIGHTED_CONTROLLERS = ["mpc", "optimal"];

const $ = (id) => byTestId(id);

const state = {
  /** Where the e-stop is pressed first (GET /api/estop's direct_url; null: through the server). */
  estopDoor: null,
  /** @type {{username: string, role: string} | null} */
  user: null,
  presets: null,
  patients: [],
  /** @type {number | null} */
  patientId: null,
  /** @type {object | null} the selected session as the server last reported it */
  session: null,
  /** @type {TelemetryClient | null} */
  telemetry: null,
  telemetryStatus: "offline",
  latched: false,
  pollTimer: null,
  /** @type {Record<string, ReturnType<typeof sliderScale>>} α and β slider scales */
  scales: {},
  /** "session" | "progress" | "admin" */
  view: "session",
  /** sessions of the selected patient, newest first */
  sessions: [],
  /** @type {number | null} the session whose summary is shown */
  summaryOf: null,
  /** whether this screen only observes the selected session (another screen controls it) */
  observing: false,
};

const api = new Api({ onUnauthorized: () => showLogin("Your login has expired: log in again.") });
const live = new LivePanel();
const legView = new LegView(api);
const sessionParams = new KeyValueEditor($("session-param-rows"), $("session-param-add"), "session-param");
const controllerParams = new KeyValueEditor($("controller-param-rows"), $("controller-param-add"), "controller-param");
const admin = new AdminView($("admin"), api);
const plan = new PlanPanel(api, fillFromPlan);
const romForm = new RomForm($("rom-rows"));
const replay = new ReplayPanel(api, $);
const suggestion = new SuggestionPanel($("suggestion-panel"), api, (reply) => {
  controllerParams.set(reply.params ?? {});
});

// ---------------------------------------------------------------- messages

let messageTimer = null;
const MESSAGE_MS = 8000;

/**
 * Show a line under the top bar. Confirmations fade after MESSAGE_MS; anything about the
 * e-stop or an error stays (`sticky`) until the next message replaces it.
 */
function message(text, { sticky = false } = {}) {
  const node = $("message");
  clearTimeout(messageTimer);
  node.textContent = text ?? "";
  node.hidden = !text;
  if (text && !sticky) messageTimer = setTimeout(() => message(null), MESSAGE_MS);
}

/**
 * Run an action, showing its error in `errorNode` (cleared first) or, with null, in the page
 * message (left as it is unless there is an error: it may be the e-stop's) instead of throwing.
 */
async function guarded(errorNode, action) {
  if (errorNode) showError(errorNode, null);
  try {
    return await action();
  } catch (err) {
    if (err instanceof ApiError && err.handled) return undefined;
    if (errorNode) showError(errorNode, err);
    else message(err.message ?? String(err), { sticky: true });
    return undefined;
  }
}

// ---------------------------------------------------------------- login

function showLogin(reason) {
  sessionStorage.removeItem(TOKEN_KEY);
  api.token = null;
  state.user = null;
  // The telemetry socket (authorised when it opened) stays: it still carries the e-stop.
  $("workspace").hidden = true;
  $("login-panel").hidden = false;
  $("current-user").hidden = true;
  $("logout").hidden = true;
  showError($("login-error"), reason ? new Error(reason) : null);
  $("login-username").focus();
}

async function enterWorkspace(user) {
  state.user = user;
  $("current-user").textContent = `${user.username} (${user.role})`;
  $("current-user").title = `Sites: ${Object.keys(user.sites || {}).join(", ") || "none"}`;
  // a member of several sites says where a new patient goes (one site: that one, unasked)
  const sites = Object.keys(user.sites || {});
  fillSelect($("patient-site"), sites.map((name) => [name]));
  $("patient-site-label").hidden = sites.length < 2;
  $("current-user").hidden = false;
  $("logout").hidden = false;
  $("login-panel").hidden = true;
  $("workspace").hidden = false;
  // technical figures and live tuning: researchers (and admins, who hold every right)
  const technical = user.role === "researcher" || user.role === "admin";
  for (const node of document.querySelectorAll(".researcher-only")) node.hidden = !technical;
  $("researcher-panel").hidden = !technical;
  $("researcher-panel").open = technical; // below the charts: open, it costs no screen above them
  $("nav").hidden = false;
  // the global admin, or a site's admin (her sites' users and audit log)
  const siteAdmin = Object.values(user.sites || {}).includes("admin");
  $("nav-admin").hidden = user.role !== "admin" && !siteAdmin;
  showView("session");
  await guarded(null, loadPresets);
  // a reload mid-session: take the session up again before anything else (the link-loss
  // policy counts from the last heartbeat of this screen)
  const resumed = await guarded(null, resumeLiveSession);
  await guarded(null, () => loadPatients(resumed?.patient_id));
  await guarded(null, refreshEstop);
  if (state.session) await guarded(null, () => refreshSession(true));
  startPolling();
}

/** The live sessions at login: take up the one this screen controlled; list them all. */
async function resumeLiveSession() {
  const sessions = await api.get("/sessions?state=live");
  const list = Array.isArray(sessions) ? sessions : [];
  showLiveSessions(list);
  const mine = Number(sessionStorage.getItem(CONTROLLING_KEY));
  const session = list.find((s) => s.id === mine);
  if (!session) return null;
  state.patientId = session.patient_id;
  await selectSession(session);
  return session;
}

function showLiveSessions(list) {
  $("live-sessions-box").hidden = !list.length;
  $("live-sessions").replaceChildren(
    ...list.map((s) => {
      const button = document.createElement("button");
      button.type = "button";
      button.dataset.testid = `live-session-${s.id}`;
      const who = (s.live?.controllers ?? []).map((c) => c.username).join(", ");
      button.textContent = `#${s.id} · ${s.state} · ${s.controller?.kind ? controllerName(s.controller.kind) : "?"}${who ? ` · controlled by ${who}` : ""}`;
      button.addEventListener("click", () =>
        guarded(null, async () => {
          const fresh = await api.get(`/sessions/${s.id}`);
          if (fresh.patient_id !== state.patientId) await loadPatients(fresh.patient_id);
          await selectSession(fresh);
        }),
      );
      const item = document.createElement("li");
      item.append(button);
      return item;
    }),
  );
}

$("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.currentTarget;
  await guarded($("login-error"), async () => {
    const reply = await api.login(form.username.value, form.password.value);
    sessionStorage.setItem(TOKEN_KEY, reply.access_token);
    form.password.value = "";
    await enterWorkspace(await api.get("/auth/me")); // with the caller's sites
  });
});

$("logout").addEventListener("click", () => {
  sessionStorage.removeItem(CONTROLLING_KEY);
  stopTelemetry();
  stopPolling();
  state.session = null;
  renderSession();
  showLogin(null);
});

// ---------------------------------------------------------------- presets and bounds

/** The [lo, hi] bounds of a value for the logged-in role (an admin gets the therapist's). */
function boundsOf(name) {
  const bounds = state.presets?.bounds?.[name];
  if (Array.isArray(bounds)) return { range: bounds, who: "" };
  if (bounds && typeof bounds === "object") {
    const who = state.user?.role === "researcher" && bounds.researcher ? "researcher" : "therapist";
    const range = bounds[who];
    return Array.isArray(range) ? { range, who } : null;
  }
  return null;
}

function applyBounds(input, hint, name) {
  const bounds = boundsOf(name);
  if (!bounds) {
    hint.textContent = "";
    return;
  }
  const [lo, hi] = bounds.range;
  input.min = String(lo);
  input.max = String(hi);
  hint.textContent = `allowed ${formatNumber(lo)} – ${formatNumber(hi)}${bounds.who ? ` (${bounds.who})` : ""}`;
}

async function loadPresets() {
  const presets = await api.get("/presets");
  state.presets = presets;
  setVocabulary(presets.vocabulary, presets.limits);
  const defaults = presets.defaults ?? {};
  fillSelect($("session-preset"), Object.keys(presets.presets ?? {}).map((k) => [k, k]), defaults.preset);
  fillSelect($("session-exoskeleton"), Object.keys(presets.exoskeletons ?? {}).map((k) => [k, k]), defaults.exoskeleton);
  fillSelect($("session-controller"), (presets.controllers ?? []).map((k) => [k, controllerName(k)]), defaults.controller);
  const fields = [
    ["session-alpha", "alpha-bounds", "alpha"],
    ["session-beta", "beta-bounds", "beta"],
    ["session-speed", "speed-bounds", "speed_kmh"],
    ["session-duration", "duration-bounds", "duration_s"],
  ];
  for (const [inputId, hintId, name] of fields) {
    applyBounds($(inputId), $(hintId), name);
    if (!$(inputId).value && defaults[name] !== undefined) $(inputId).value = String(defaults[name]);
  }
  romForm.setBounds(presets.bounds?.rom_deg ?? {}, presets.range_of_motion_deg?.walking ?? {});
  for (const name of ["alpha", "beta"]) {
    const slider = $(`${name}-slider`);
    const bounds = boundsOf(name);
    slider.min = "0";
    slider.max = String(STEPS);
    slider.step = "1";
    if (bounds) state.scales[name] = sliderScale(bounds.range);
    else delete state.scales[name];
  }
  syncWeightInputs();
}

/** Whether a controller kind has the α/β weights (its defaults list them). */
function takesWeights(kind) {
  const defaults = state.presets?.controller_defaults?.[kind];
  if (defaults && typeof defaults === "object") return "alpha" in defaults && "beta" in defaults;
  return WEIGHTED_CONTROLLERS.includes(kind);
}

/** α and β only mean something to the optimising controllers: disable them for the others. */
function syncWeightInputs({ resetWeights = false } = {}) {
  const kind = $("session-controller").value;
  const weighted = takesWeights(kind);
  for (const id of ["session-alpha", "session-beta"]) $(id).disabled = !weighted;
  if (resetWeights && weighted) {
    // each kind's own defaults: optimal's α is not the MPC's
    const own = state.presets?.controller_defaults?.[kind] ?? {};
    for (const name of ["alpha", "beta"]) {
      const value = own[name] ?? state.presets?.defaults?.[name];
      if (typeof value === "number") $(`session-${name}`).value = String(value);
    }
  }
  // researchers see the kind's defaults; only the rows they change are sent
  const defaults = { ...(state.presets?.controller_defaults?.[kind] ?? {}) };
  delete defaults.alpha;
  delete defaults.beta;
  sessionParams.set(defaults);
}

$("session-controller").addEventListener("change", () => syncWeightInputs({ resetWeights: true }));

// ---------------------------------------------------------------- patients

function patientLabel(p) {
  return [p.code, p.birth_year ? `born ${p.birth_year}` : null, p.affected_side !== "none" ? `${p.affected_side} side` : null]
    .filter(Boolean)
    .join(" · ");
}

function patientDetail(p) {
  return [
    p.height_m ? `${p.height_m} m` : null,
    p.mass_kg ? `${p.mass_kg} kg` : null,
    `affected side: ${p.affected_side}`,
    p.notes || null,
  ]
    .filter(Boolean)
    .join(" · ");
}

async function loadPatients(preferred) {
  const patients = await api.get("/patients");
  state.patients = Array.isArray(patients) ? patients : (patients?.patients ?? []);
  const select = $("patient-select");
  fillSelect(
    select,
    [["", state.patients.length ? "— choose a patient —" : "— no patient yet —"], ...state.patients.map((p) => [p.id, patientLabel(p)])],
    preferred ?? state.patientId,
  );
  // the patient asked for (just created, or a live session's) wins over the one shown before
  const wanted = preferred ?? state.patientId;
  if (wanted !== null && wanted !== undefined && state.patients.some((p) => p.id === wanted)) select.value = String(wanted);
  await selectPatient(select.value ? Number(select.value) : null);
}

/** The devices of the patient's site in the new-session form (its only one chosen). */
async function fillDevices(patient) {
  if (state.devices === undefined) {
    const devices = await api.get("/devices").catch(() => []);
    state.devices = Array.isArray(devices) ? devices : [];
  }
  const ours = state.devices.filter((d) => !patient || !patient.site || d.site === patient.site);
  const options = ours.map((d) => [d.name, `${d.name} (${d.plant}${d.session ? `, in session #${d.session}` : ""})`]);
  fillSelect($("session-device"), ours.length === 1 ? options : [["", "— choose a device —"], ...options], ours[0]?.name);
}

async function selectPatient(id) {
  const changed = id !== state.patientId;
  state.patientId = id;
  const patient = state.patients.find((p) => p.id === id);
  await fillDevices(patient);
  $("patient-detail").textContent = patient ? patientDetail(patient) : "";
  $("session-form-title").textContent = patient ? `New session for ${patient.code}` : "New session";
  $("session-create").disabled = id === null;
  if (changed) $("progress").replaceChildren();
  await loadSessions();
  if (changed) await guarded($("plan-error"), () => plan.load(id));
  if (state.view === "progress") await guarded($("progress-error"), loadProgress);
}

$("patient-select").addEventListener("change", (event) => {
  const value = event.currentTarget.value;
  guarded(null, () => selectPatient(value ? Number(value) : null));
});

function togglePatientForm(open) {
  $("patient-form").hidden = !open;
  $("patient-new").setAttribute("aria-expanded", String(open));
  if (open) $("patient-code").focus();
}

$("patient-new").addEventListener("click", () => togglePatientForm($("patient-form").hidden));
$("patient-cancel").addEventListener("click", () => togglePatientForm(false));

$("patient-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const form = event.currentTarget;
  await guarded($("patient-error"), async () => {
    const created = await api.post("/patients", {
      code: form.code.value.trim(),
      birth_year: number(form.birth_year),
      height_m: number(form.height_m),
      mass_kg: number(form.mass_kg),
      affected_side: form.affected_side.value,
      notes: form.notes.value,
      site: form.site.value || undefined,
    });
    form.reset();
    togglePatientForm(false);
    await loadPatients(created.id);
    message(`Patient ${created.code} created.`);
  });
});

let normalReference = null;

async function loadProgress() {
  const patient = state.patients.find((p) => p.id === state.patientId);
  $("progress-patient").textContent = patient ? patient.code : MISSING;
  if (state.patientId === null) {
    $("progress").replaceChildren();
    return;
  }
  normalReference ??= await api.get("/reference/normal");
  const progress = await api.get(`/patients/${state.patientId}/progress`);
  const actuated = [...new Set(state.sessions.flatMap((s) => actuatedJoints(s.exoskeleton)))];
  renderProgress($("progress"), progress, normalReference, actuated);
}

/** The joints an exoskeleton configuration drives (from /api/presets). */
function actuatedJoints(configuration) {
  const modes = state.presets?.exoskeletons?.[configuration] ?? {};
  return Object.entries(modes).filter(([, mode]) => mode === "active").map(([joint]) => joint);
}

// ---------------------------------------------------------------- views

/** Session (setup and live), Progress (full width) or Admin. The e-stop stays in the top bar. */
function showView(view) {
  state.view = view;
  $("workspace").dataset.view = view;
  $("workspace").classList.toggle("single", view !== "session");
  $("setup-panel").hidden = view !== "session";
  $("live-panel").hidden = view !== "session";
  $("progress-panel").hidden = view !== "progress";
  $("admin-panel").hidden = view !== "admin";
  for (const tab of document.querySelectorAll(".views .tab")) {
    tab.setAttribute("aria-pressed", String(tab.dataset.view === view));
  }
  if (view === "progress") guarded($("progress-error"), loadProgress);
  if (view === "admin") guarded(null, () => admin.load(state.user?.role === "admin"));
  if (view === "session") for (const c of live.group.charts) c.resize();
}

for (const tab of document.querySelectorAll(".views .tab")) {
  tab.addEventListener("click", () => showView(tab.dataset.view));
}
$("progress-refresh").addEventListener("click", () => guarded($("progress-error"), loadProgress));

// ---------------------------------------------------------------- sessions

async function loadSessions() {
  const list = $("session-list");
  if (state.patientId === null) {
    list.replaceChildren();
    state.sessions = [];
    fillCompare();
    return;
  }
  const reply = await api.get(`/sessions?patient_id=${encodeURIComponent(state.patientId)}`);
  const sessions = Array.isArray(reply) ? reply : (reply?.sessions ?? []);
  state.sessions = sessions.slice().sort((a, b) => b.id - a.id);
  fillCompare();
  list.replaceChildren(
    ...sessions
      .slice()
      .sort((a, b) => b.id - a.id)
      .map((s) => {
        const button = document.createElement("button");
        button.type = "button";
        button.dataset.testid = `session-item-${s.id}`;
        button.setAttribute("aria-current", String(state.session?.id === s.id));
        const when = s.created_at ? new Date(s.created_at).toLocaleString() : "";
        button.textContent = `#${s.id} · ${s.controller?.kind ? controllerName(s.controller.kind) : "?"} · ${s.preset} · ${s.state} · ${when}`;
        // the list may be a few seconds old: show the session as it is now
        button.addEventListener("click", () => guarded(null, async () => selectSession(await api.get(`/sessions/${s.id}`))));
        const item = document.createElement("li");
        item.append(button);
        return item;
      }),
  );
}

function number(input) {
  return input.value.trim() === "" ? null : Number(input.value);
}

$("session-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  await guarded($("session-error"), async () => {
    if (state.patientId === null) throw new Error("Choose or create a patient first.");
    const extra = state.user?.role === "researcher" || state.user?.role === "admin" ? sessionParams.changed() : {};
    const kind = $("session-controller").value;
    const weighted = takesWeights(kind);
    const body = {
      patient_id: state.patientId,
      preset: $("session-preset").value,
      exoskeleton: $("session-exoskeleton").value,
      controller: { ...extra, kind },
      alpha: weighted ? number($("session-alpha")) : null,
      beta: weighted ? number($("session-beta")) : null,
      speed_kmh: number($("session-speed")),
      duration_s: number($("session-duration")),
    };
    const ceiling = number($("session-ceiling"));
    if (weighted && ceiling !== null) body.stiffness_max_nm_per_rad = ceiling;
    const policy = $("session-link-loss").value;
    if (policy) body.link_loss = { policy };
    const rom = romForm.value();
    if (rom) body.rom_deg = rom;
    const device = $("session-device").value;
    if (device) body.device = device;
    const created = await api.post("/sessions", body);
    await guarded($("plan-error"), () =>
      plan.created({ controller: kind, alpha: body.alpha, beta: body.beta, stiffness_max_nm_per_rad: body.stiffness_max_nm_per_rad ?? null, speed_kmh: body.speed_kmh, duration_s: body.duration_s }),
    );
    await selectSession(created);
    await loadSessions();
  });
});

/** Make `session` the one the live panel shows and controls. */
async function selectSession(session) {
  const other = state.session?.id !== session.id;
  state.session = session;
  if (other) {
    // another screen controls it (and this one did not): observe until control is handed over
    const elsewhere = (session.live?.controllers ?? []).filter((c) => c.device !== DEVICE);
    const mine = Number(sessionStorage.getItem(CONTROLLING_KEY)) === session.id;
    state.observing = LIVE.has(session.state) && elsewhere.length > 0 && !mine;
    if (!state.observing && LIVE.has(session.state)) sessionStorage.setItem(CONTROLLING_KEY, String(session.id));
  }
  if (other) {
    stopTelemetry();
    live.reset(bedsideOf(session));
    state.summaryOf = null;
    $("summary").replaceChildren();
    $("compare").replaceChildren();
    showError($("control-error"), null);
    showError($("report-error"), null);
    $("weights-status").textContent = "";
    controllerParams.set(controllerParamsOf(session.controller));
    $("controller-result").textContent = "";
    for (const item of document.querySelectorAll('[data-testid^="session-item-"]')) {
      item.setAttribute("aria-current", String(item.dataset.testid === `session-item-${session.id}`));
    }
  }
  renderSession();
  fillCompare();
  ensureTelemetry();
}

/** What the bedside figures need of a session: driven joints, speed, stiffness ceiling. */
function bedsideOf(session) {
  const params = session.controller ?? {};
  return {
    actuated: actuatedJoints(session.exoskeleton),
    speedKmh: typeof session.speed_kmh === "number" ? session.speed_kmh : null,
    ceiling: typeof params.stiffness_max_nm_per_rad === "number" ? params.stiffness_max_nm_per_rad : vocabulary.stiffnessCeiling,
  };
}

function controllerParamsOf(controller) {
  const params = { ...(controller?.params ?? controller ?? {}) };
  delete params.kind;
  return params;
}

function renderSession() {
  const s = state.session;
  const st = s?.state ?? null;
  const safety = s?.live?.safety_state ?? null;
  const held = safety === "stopped" || safety === "estop";
  const watching = state.observing && LIVE.has(st);
  const remote = Boolean(s?.read_only); // another server of the database runs it
  const locked = watching || remote;
  $("session-id").textContent = s ? String(s.id) : MISSING;
  $("session-state").textContent = s ? robotState(s) : "no session selected";
  $("session-state").dataset.state = held ? safety : (st ?? "");
  renderSafetyBanner(s);
  renderControlBanner(s, watching);
  const dropped = Math.max(s?.live?.dropped_frames ?? 0, s?.dropped_frames ?? 0);
  $("dropped").hidden = !(dropped > 0);
  $("dropped").textContent = dropped > 0 ? `${dropped} telemetry frames could not be stored (the report shows when).` : "";
  $("session-summary").textContent = s
    ? `${s.controller?.kind ?? "?"} controller · preset ${s.preset} · ${s.exoskeleton} exoskeleton · ` +
      `${formatNumber(s.speed_kmh)} km/h · ${formatNumber(s.duration_s)} s planned` +
      (s.end_reason ? ` · ended: ${s.end_reason}` : "") +
      (remote ? ` · runs on server ${s.server} (${s.server_url}): shown read-only here` : "") +
      (s.live?.link_loss === "lost" ? ` · ${linkLossWords(linkLossMode(s.live.assistance_scale))}` : "")
    : "";
  $("session-start").disabled = st !== "created" || remote;
  $("session-pause").disabled = st !== "running" || held || locked;
  $("session-resume").disabled = st !== "paused" || held || state.latched || locked;
  $("session-resume").title = held
    ? "A safety stop or the e-stop holds: reset it first"
    : `Assistance ramps back in from zero ${rampWords()}`;
  $("session-stop").disabled = !LIVE.has(st) || locked;
  $("session-discard").disabled = st !== "created";
  $("reports").hidden = !TERMINAL.has(st);
  $("summary-panel").hidden = !TERMINAL.has(st);
  if (TERMINAL.has(st) && state.summaryOf !== s.id) {
    state.summaryOf = s.id;
    guarded($("summary-error"), loadSummary);
  }
  $("controller-apply").disabled = !s || TERMINAL.has(st) || remote;
  const weighted = Boolean(s) && takesWeights(s.controller?.kind);
  $("weights-panel").disabled = !weighted;
  for (const name of ["alpha", "beta"]) {
    const slider = $(`${name}-slider`);
    const scale = state.scales[name];
    slider.disabled = !LIVE.has(st) || st === "starting" || !weighted || !scale || locked;
    const value = s ? (s[name] ?? state.presets?.defaults?.[name]) : null;
    if (scale && typeof value === "number" && !slider.matches(":active, :focus")) {
      slider.value = String(scale.toSlider(value));
      $(`${name}-slider-value`).textContent = formatNumber(value);
    }
    if (typeof s?.[name] === "number" && !weights.inFlight && !weights.dirty) {
      $(`${name}-value`).textContent = formatNumber(s[name]);
    }
  }
  live.setFallback(s?.live ?? null, TERMINAL.has(st));
  suggestion.setSession(s ?? null);
  replay.setSession(TERMINAL.has(st) ? s : null);
}

/** A stop holds the session: say what, where, how far, and what to do (never scrolls away). */
function renderSafetyBanner(s) {
  const status = s?.live ?? null;
  const safety = status?.safety_state ?? null;
  const stop = status?.stop ?? (safety === "estop" ? { kind: "estop" } : null);
  const show = LIVE.has(s?.state) && (safety === "stopped" || safety === "estop");
  $("safety-banner").hidden = !show;
  if (!show) {
    $("safety-reset-ask").hidden = true;
    return;
  }
  const shown = stop ?? { kind: "unknown", message: "a safety stop" };
  const at = typeof shown.t_s === "number" ? ` at ${shown.t_s.toFixed(2)} s` : "";
  const cause = `${shown.again ? "Stopped again" : "Stopped"} by safety: ${eventSentence(shown)}${at}.`;
  // a stop that re-triggered after a reset: the message (which said "paused, press Resume")
  // says so too, once per stop
  if (shown.again) stoppedAgain(s.id, shown);
  if (status?.stop) liveStop(status.stop);
  if ($("safety-banner-cause").textContent !== cause) $("safety-banner-cause").textContent = cause;
  const advice = stopAdvice(shown);
  if ($("safety-banner-advice").textContent !== advice) $("safety-banner-advice").textContent = advice;
  // the e-stop has its own reset, apart (top of the page); this one is the session's own
  $("safety-reset").hidden = safety !== "stopped" || state.observing;
}

let againSaid = "";

/** Say once per stop that a session stopped again after its safety reset. */
function stoppedAgain(id, stop) {
  const key = `${id}|${stop.kind}|${stop.t_s}`;
  if (key === againSaid) return;
  againSaid = key;
  message(`Safety reset for session ${id}, but it stopped again: ${eventSentence(stop)}. Check the patient before the next reset.`, { sticky: true });
}

/** Keep the server's stop in the event list (a stop before this page connected included). */
function liveStop(stop) {
  live.noteStop(stop);
}

function renderControlBanner(s, watching) {
  $("control-banner").hidden = !watching;
  if (!watching) return;
  const who = (s.live?.controllers ?? []).filter((c) => c.device !== DEVICE).map((c) => c.username);
  $("control-text").textContent = who.length
    ? `Observing: ${[...new Set(who)].join(", ")} controls this session from another screen. The E-STOP works from here.`
    : "Observing: this screen changes nothing. The E-STOP works from here.";
}

$("take-control").addEventListener("click", () =>
  guarded($("control-error"), async () => {
    if (!state.session) return;
    state.observing = false;
    sessionStorage.setItem(CONTROLLING_KEY, String(state.session.id));
    stopTelemetry();
    ensureTelemetry({ takeControl: true });
    renderSession();
    message(`This screen now controls session ${state.session.id}.`);
  }),
);

$("safety-reset").addEventListener("click", () => {
  $("safety-reset-ask").hidden = false;
  $("safety-reset-reason").focus();
});
$("safety-reset-cancel").addEventListener("click", () => {
  $("safety-reset-ask").hidden = true;
});
$("safety-reset-confirm").addEventListener("click", () =>
  guarded($("safety-reset-error"), async () => {
    const s = state.session;
    if (!s) return;
    const reason = $("safety-reset-reason").value.trim();
    if (!reason) throw new Error("Give a reason for the reset (what was checked).");
    const before = s.live?.stop ? `${s.live.stop.kind}|${s.live.stop.t_s}` : "";
    await api.post(`/sessions/${s.id}/safety/reset`, { reason });
    $("safety-reset-ask").hidden = true;
    $("safety-reset-reason").value = "";
    // what the message says is what the session does: paused and resumable, or stopped again
    // (the joint still beyond its limit re-triggers the stop at the next tick)
    let fresh = s;
    for (let i = 0; i < 8; i += 1) {
      await refreshSession(true);
      fresh = state.session;
      const stop = fresh?.live?.stop;
      const held = holds(fresh?.live?.safety_state);
      if (!held || (stop && `${stop.kind}|${stop.t_s}` !== before)) break;
      await new Promise((resolve) => setTimeout(resolve, 250));
    }
    const stop = fresh?.live?.stop;
    if (holds(fresh?.live?.safety_state) && stop) {
      stoppedAgain(s.id, stop);
    } else {
      message(`Safety reset for session ${s.id}: it is paused at zero torque. Press Resume to ramp assistance back in ${rampWords()}.`, { sticky: true });
    }
  }),
);

/** Whether a safety state holds the robot at zero torque (a stop or the e-stop). */
function holds(safety) {
  return safety === "stopped" || safety === "estop";
}

async function refreshSession(force = false) {
  if (!state.session || !api.token) return;
  if (!force && TERMINAL.has(state.session.state)) return; // an ended session changes no more
  const before = state.session.state;
  const fresh = await api.get(`/sessions/${state.session.id}`);
  if (state.session?.id !== fresh.id) return;
  state.session = fresh;
  renderSession();
  if (force || fresh.state !== before) {
    ensureTelemetry();
    await loadSessions();
  }
}

/** What the page says while a lifecycle call is under way (a start spawns the loop: seconds). */
const BUSY_TEXT = {
  start: "Starting the control loop…",
  pause: "Pausing…",
  resume: "Resuming…",
  stop: "Stopping: zero torque, storing the rest of the session…",
};

for (const action of ["start", "pause", "resume", "stop"]) {
  const button = $(`session-${action}`);
  button.addEventListener("click", () =>
    guarded($("control-error"), async () => {
      if (!state.session) return;
      button.disabled = true;
      button.setAttribute("aria-busy", "true");
      $("session-state").dataset.busy = action;
      message(BUSY_TEXT[action], { sticky: true });
      try {
        const reply = await api.post(`/sessions/${state.session.id}/${action}`);
        state.session = reply;
        if (action === "start") {
          state.observing = false;
          sessionStorage.setItem(CONTROLLING_KEY, String(reply.id));
        }
        if (action === "resume") message(`Resumed: assistance ramps back in from zero ${rampWords()}.`);
      } finally {
        button.removeAttribute("aria-busy");
        delete $("session-state").dataset.busy;
        if ($("message").textContent === BUSY_TEXT[action]) message(null);
        if (action === "stop") sessionStorage.removeItem(CONTROLLING_KEY);
        renderSession();
      }
      ensureTelemetry();
      await loadSessions();
    }),
  );
}

// ---------------------------------------------------------------- telemetry

function setConnection(status, info) {
  const node = $("connection");
  const text = {
    offline: "offline",
    connecting: "connecting…",
    live: "live",
    stale: "connected, no data",
    closed: "disconnected",
    refused: `refused${info ? `: ${info}` : ""}`,
  }[status];
  if (node.textContent !== text) node.textContent = text;
  node.className = `conn conn-${status}`;
}

/** Open the socket while the selected session runs (or is paused), close it once it ended. */
function ensureTelemetry({ takeControl = false } = {}) {
  const s = state.session;
  if (!s || !LIVE.has(s.state)) {
    // let the last frames arrive, then close
    if (state.telemetry) setTimeout(() => { if (!state.session || !LIVE.has(state.session.state)) stopTelemetry(); }, 1500);
    return;
  }
  if (state.telemetry && (state.telemetry.open || state.telemetryStatus === "connecting")) return;
  if (!api.token) return;
  const id = s.id;
  const client = state.telemetry ?? new TelemetryClient({
    url: async () => {
      const url = telemetryUrl(id, await api.post("/stream-tickets"), { control: !state.observing, device: DEVICE, takeControl });
      takeControl = false; // once: a reconnection keeps what the server holds
      return url;
    },
    onFrame: (frame) => {
      live.onFrame(frame);
      legView.onFrame(frame);
    },
    onReply: onSocketReply,
    // the loop has ended (duration reached, a fault): the REST state says how
    onNotice: (notice) => {
      if (notice.type === "end") showLoopNotice(notice.cause);
      if (notice.type === "end") guarded(null, () => refreshSession());
      if (notice.type === "control" && notice.controlling === false) {
        state.observing = true;
        if (Number(sessionStorage.getItem(CONTROLLING_KEY)) === id) sessionStorage.removeItem(CONTROLLING_KEY);
        message(`${notice.by ?? "Another screen"} took control of session ${id}: this screen now observes.`, { sticky: true });
        renderSession();
      }
    },
    onStatus: (status, info) => {
      state.telemetryStatus = status;
      if (status === "refused") setConnection("refused", info);
      else if (status !== "open") setConnection(status);
    },
    shouldReconnect: () => Boolean(api.token) && state.session?.id === id && LIVE.has(state.session.state),
  });
  state.telemetry = client;
  client.connect();
}

function stopTelemetry() {
  if (state.telemetry) state.telemetry.close();
  state.telemetry = null;
  state.telemetryStatus = "offline";
  setConnection("offline");
}

function onSocketReply(reply, request) {
  if (request?.type === "set_weights") {
    showWeightsReply(reply.type === "ack", reply.type === "ack" ? reply : reply.detail);
  } else if (request?.type === "estop") {
    if (reply.type === "ack") noteEstopAck(reply);
    if (reply.type === "error") message(`E-stop on the live socket refused: ${formatDetailShort(reply.detail)}`, { sticky: true });
  } else if (reply.type === "error") {
    message(`Server: ${formatDetailShort(reply.detail)}`, { sticky: true });
  }
}

function formatDetailShort(detail) {
  return typeof detail === "string" ? detail : JSON.stringify(detail);
}

// ---------------------------------------------------------------- live weights

// One set_weights in flight at a time: while the server works on one, slider moves only
// update the wanted values, and the newest is sent when the answer comes. Dragging a slider
// thus never queues a backlog of stale weights on the server, and "acknowledged" is shown
// only once the values the slider shows are the values in force.
const weights = { inFlight: false, dirty: false, sentAt: 0, watchdog: null };
const WEIGHTS_REPLY_TIMEOUT_MS = 3000;

function showWeightsReply(ok, detail) {
  clearTimeout(weights.watchdog);
  weights.inFlight = false;
  const status = $("weights-status");
  if (ok) {
    const values = detail && typeof detail === "object" ? detail : {};
    for (const name of ["alpha", "beta"]) {
      if (typeof values[name] === "number") $(`${name}-value`).textContent = formatNumber(values[name]);
    }
    status.textContent = weights.dirty ? "sending…" : "acknowledged";
    status.className = weights.dirty ? "" : "ok";
    if (!weights.dirty) {
      const a = typeof values.alpha === "number" ? formatNumber(values.alpha) : "?";
      const b = typeof values.beta === "number" ? formatNumber(values.beta) : "?";
      live.mark("weights", `guidance ${a} · effort ${b}`);
    }
  } else {
    status.textContent = `refused: ${formatDetailShort(detail)}`;
    status.className = "error";
  }
  if (weights.dirty) sendWeights();
}

function wantWeights() {
  weights.dirty = true;
  $("weights-status").textContent = "sending…";
  $("weights-status").className = "";
  if (!weights.inFlight) sendWeights();
}

async function sendWeights() {
  if (!state.session || weights.inFlight) return;
  const wanted = {};
  for (const name of ["alpha", "beta"]) {
    const scale = state.scales[name];
    if (!scale) return;
    wanted[name] = scale.fromSlider(Number($(`${name}-slider`).value));
  }
  weights.dirty = false;
  weights.inFlight = true;
  weights.sentAt = performance.now();
  // a reply lost with a dropped socket must not block the sliders for good
  weights.watchdog = setTimeout(() => showWeightsReply(false, "no answer from the server"), WEIGHTS_REPLY_TIMEOUT_MS);
  if (state.telemetry?.send({ type: "set_weights", ...wanted })) return;
  // no live socket: the REST route applies the same bounds at the same tick boundary
  try {
    showWeightsReply(true, await api.patch(`/sessions/${state.session.id}/weights`, wanted));
  } catch (err) {
    showWeightsReply(false, err.message);
  }
}

const WEIGHT_WORDS = { alpha: "guidance α", beta: "effort β" };
const jumpAsk = { box: $("weights-jump-ask"), text: $("weights-jump-text"), yes: $("weights-jump-yes"), no: $("weights-jump-no") };
for (const name of ["alpha", "beta"]) {
  const slider = $(`${name}-slider`);
  guardJumps(slider, jumpAsk, (target) => {
    const scale = state.scales[name];
    const now = scale ? formatNumber(scale.fromSlider(Number(slider.value))) : "?";
    const next = scale ? formatNumber(scale.fromSlider(target)) : "?";
    return `Change ${WEIGHT_WORDS[name]} from ${now} to ${next} for the walking patient?`;
  });
  slider.addEventListener("input", () => {
    const scale = state.scales[name];
    if (scale) $(`${name}-slider-value`).textContent = formatNumber(scale.fromSlider(Number(slider.value)));
    wantWeights();
  });
}

// ---------------------------------------------------------------- researcher: controller

$("controller-apply").addEventListener("click", () =>
  guarded($("controller-error"), async () => {
    if (!state.session) return;
    const params = controllerParams.changed();
    if (!Object.keys(params).length) throw new Error("Nothing changed: edit a value or add a parameter.");
    const reply = await api.patch(`/sessions/${state.session.id}/controller`, params);
    $("controller-result").textContent = `In force (${reply.kind}): ${JSON.stringify(reply.params)}`;
    controllerParams.set(reply.params ?? {});
  }),
);

// ---------------------------------------------------------------- e-stop

function setLatched(latched, onDisk = true) {
  state.latched = Boolean(latched);
  $("estop-latched").hidden = !state.latched;
  $("estop-reset-panel").hidden = !state.latched;
  // a latch the server has not fsynced yet would not survive its restart: say so
  $("estop-not-on-disk").hidden = !(state.latched && onDisk === false);
  if (!state.latched) $("estop-reset-ask").hidden = true;
}

async function estop() {
  const viaSocket = state.telemetry?.send({ type: "estop" }) ?? false;
  if (!api.token) {
    message(
      viaSocket
        ? "E-STOP sent on the live socket. Log in to confirm the latch."
        : "E-STOP NOT SENT: not logged in. Use the hardware emergency stop.",
      { sticky: true },
    );
    return;
  }
  try {
    const reply = (await pressAtTheDoor()) ?? (await api.post("/estop"));
    setLatched(reply.latched, reply.durable);
    if (reply.via === "direct") setTimeout(() => refreshEstop().catch(() => {}), 500);
    const ids = Array.isArray(reply.sessions) && reply.sessions.length ? ` (sessions ${reply.sessions.join(", ")})` : "";
    message(`E-STOP latched${ids}. Reset it before starting again.`, { sticky: true });
    noteEstopAck(reply);
  } catch (err) {
    message(
      `E-STOP NOT CONFIRMED by the server: ${err.message}.` +
        (viaSocket ? " It was also sent on the live socket." : "") +
        " Use the hardware emergency stop.",
      { sticky: true },
    );
  }
  await guarded(null, () => refreshSession());
}

/**
 * Press at the e-stop listener's own door (GET /api/estop's direct_url), which no other
 * traffic of the web server can delay; the token goes as the body, so the browser sends one
 * simple request (no CORS preflight). Null where there is no door or it did not answer: the
 * caller then presses through the server.
 */
async function pressAtTheDoor() {
  if (!state.estopDoor) return null;
  try {
    const r = await fetch(state.estopDoor, {
      method: "POST",
      body: api.token,
      headers: { "Content-Type": "text/plain" },
      cache: "no-store",
    });
    return r.ok ? await r.json() : null;
  } catch {
    return null;
  }
}

/**
 * An e-stop reply (the door's, REST's or the socket's ack) names the tick at which the shown
 * session's loop acted on the press: the badge says "estop" from it, and nothing older may
 * undo that (js/safetyclock.js).
 */
function noteEstopAck(reply) {
  const id = state.session?.id;
  if (id == null) return;
  const ack = reply?.acknowledged?.[String(id)];
  live.noteEstop(ack);
  // a loop that acknowledged the press with the word released did not stop: never "latched"
  if (ack && ack.estop === false) {
    message(`E-STOP NOT CONFIRMED by session ${id}'s loop (it acted on a released e-stop word at tick ${ack.tick}). Use the hardware emergency stop.`, { sticky: true });
  }
}

function noteEstop(reply) {
  state.estopDoor = reply.direct_url ?? null;
  setLatched(reply.latched, reply.durable);
}

async function refreshEstop() {
  noteEstop(await api.get("/estop"));
}

$("estop").addEventListener("click", estop);
document.addEventListener("keydown", (event) => {
  if (event.key === "Escape" && !event.repeat) {
    event.preventDefault();
    estop();
  }
});

// Resetting is two clicks, apart from the E-STOP button: a reset must be meant.
$("estop-reset").addEventListener("click", () => {
  $("estop-reset-ask").hidden = false;
});
$("estop-reset-cancel").addEventListener("click", () => {
  $("estop-reset-ask").hidden = true;
});
$("estop-reset-confirm").addEventListener("click", () =>
  guarded(null, async () => {
    const reply = await api.post("/estop/reset");
    setLatched(reply.latched);
    const n = Array.isArray(reply.sessions) ? reply.sessions.length : 0;
    const ids = n === 1 ? `Session ${reply.sessions[0]} is` : n > 1 ? `Sessions ${reply.sessions.join(", ")} are` : "Every session is";
    message(
      reply.latched
        ? "E-stop still latched."
        : `E-stop reset. ${ids} paused at zero torque: press Resume on each to ramp assistance back in ${rampWords()}.`,
      { sticky: true },
    );
    await refreshSession(true);
  }),
);

// ---------------------------------------------------------------- reports

for (const link of document.querySelectorAll("[data-path]")) {
  link.addEventListener("click", (event) => {
    event.preventDefault();
    guarded($("report-error"), async () => {
      if (!state.session) return;
      const id = state.session.id;
      const pdf = link.dataset.path.endsWith(".pdf");
      const started = performance.now();
      const box = $("report-progress");
      const tick = () => {
        const s = Math.round((performance.now() - started) / 1000);
        $("report-progress-text").textContent = `Building the ${link.dataset.path.startsWith("report-technical") ? "technical" : "clinical"} report… ${s} s (the first time takes seconds; then it is kept)`;
      };
      let timer = null;
      if (pdf) {
        box.hidden = false;
        tick();
        timer = setInterval(tick, 500);
      }
      let blob;
      let filename;
      try {
        ({ blob, filename } = await api.download(`/sessions/${id}/${link.dataset.path}`));
      } finally {
        clearInterval(timer);
        box.hidden = true;
      }
      const url = URL.createObjectURL(blob);
      const anchor = document.createElement("a");
      anchor.href = url;
      anchor.download = filename ?? `session-${id}-${link.dataset.path}`;
      document.body.append(anchor);
      anchor.click();
      anchor.remove();
      setTimeout(() => URL.revokeObjectURL(url), 60_000);
    });
  });
}

// ---------------------------------------------------------------- viewer

// The leg view (3D or its 2D fallback) is opt-in per screen: js/legview.js.

// ---------------------------------------------------------------- polling and drawing

function startPolling() {
  stopPolling();
  state.pollTimer = setInterval(() => {
    if (!api.token) return;
    // a failed poll is retried next second; a 401 has already shown the login form
    refreshSession().catch(() => {});
    api.get("/estop").then(noteEstop, () => {});
  }, POLL_MS);
}

function stopPolling() {
  clearInterval(state.pollTimer);
  state.pollTimer = null;
}

setInterval(() => {
  const client = state.telemetry;
  const fps = client ? client.fps : 0;
  const fpsText = String(Math.round(fps));
  if ($("fps").textContent !== fpsText) $("fps").textContent = fpsText;
  $("latency").textContent = client?.latencyMs != null && fps > 0 ? formatNumber(client.latencyMs, 2) : MISSING;
  if (client && state.telemetryStatus === "open") setConnection(fps > 0 ? "live" : "stale");
}, 250);

function frameLoop() {
  live.render();
  legView.render();
  requestAnimationFrame(frameLoop);
}
requestAnimationFrame(frameLoop);
watchStore($("store-notice"));

// ---------------------------------------------------------------- start

(async () => {
  setConnection("offline");
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (!token) {
    showLogin(null);
    return;
  }
  api.token = token;
  try {
    await enterWorkspace(await api.get("/auth/me"));
  } catch (err) {
    if (!(err instanceof ApiError && err.handled)) showLogin(err.message);
  }
})();

// ---------------------------------------------------------------- end of session

async function loadSummary() {
  const s = state.session;
  if (!s) return;
  const summary = await api.get(`/sessions/${s.id}/summary`);
  if (state.session?.id !== s.id) return;
  renderSummary($("summary"), summary);
  const notes = $("session-notes");
  if (!notes.matches(":focus")) notes.value = summary.notes ?? "";
  showSignoff(summary);
}

function showSignoff(summary) {
  const signed = Boolean(summary.signed_off_at);
  $("session-notes").readOnly = signed;
  $("notes-save").disabled = signed;
  $("signoff").disabled = signed;
  $("signoff-status").textContent = signed
    ? `Signed off by ${summary.signed_off_by} on ${new Date(summary.signed_off_at).toLocaleString()}: the notes are final.`
    : "Not signed off yet.";
}

async function saveNotes() {
  const s = state.session;
  if (!s) return;
  await api.patch(`/sessions/${s.id}/notes`, { notes: $("session-notes").value });
  $("signoff-status").textContent = "Notes saved.";
}

$("notes-save").addEventListener("click", () => guarded($("summary-error"), saveNotes));
$("signoff").addEventListener("click", () =>
  guarded($("summary-error"), async () => {
    const s = state.session;
    if (!s) return;
    await saveNotes(); // what the therapist typed is what is signed
    const summary = await api.post(`/sessions/${s.id}/signoff`);
    renderSummary($("summary"), summary);
    showSignoff(summary);
    message(`Session ${s.id} signed off.`);
  }),
);

/** The other sessions of the patient that can be compared with the selected one. */
function fillCompare() {
  const current = state.session?.id;
  const others = state.sessions.filter((s) => s.id !== current && s.started_at);
  fillSelect(
    $("compare-select"),
    others.map((s) => [s.id, `#${s.id} · ${new Date(s.started_at).toLocaleDateString()} · ${s.controller?.kind ?? "?"}`]),
    others[0]?.id,
  );
  $("compare-button").disabled = !others.length;
}

$("compare-button").addEventListener("click", () =>
  guarded($("summary-error"), async () => {
    const s = state.session;
    const other = $("compare-select").value;
    if (!s || !other) return;
    const reply = await api.get(`/sessions/${s.id}/compare/${encodeURIComponent(other)}`);
    renderComparison($("compare"), reply.sessions);
  }),
);

// ---------------------------------------------------------------- discard and repeat

$("session-discard").addEventListener("click", () =>
  guarded($("control-error"), async () => {
    const s = state.session;
    if (!s || s.state !== "created") return;
    await api.request("DELETE", `/sessions/${s.id}`);
    stopTelemetry();
    state.session = null;
    live.reset();
    renderSession();
    $("session-id").textContent = MISSING;
    message(`Session ${s.id} discarded: it never started.`);
    await loadSessions();
  }),
);

/** Fill the new-session form with the settings of the patient's last session. */
/** The plan's values into the new-session form (the controller first: it decides the weights). */
function fillFromPlan(values) {
  const set = (id, value) => {
    if (value !== null && value !== undefined) $(id).value = String(value);
  };
  set(FORM_INPUTS.controller, values.controller);
  syncWeightInputs();
  for (const [name, id] of Object.entries(FORM_INPUTS)) if (name !== "controller") set(id, values[name]);
  $("repeat-status").textContent = "";
}

$("session-repeat").addEventListener("click", () =>
  guarded($("session-error"), async () => {
    const last = state.sessions.find((s) => s.started_at) ?? state.sessions[0];
    if (!last) throw new Error("This patient has no earlier session to repeat.");
    const set = (id, value) => {
      if (value !== null && value !== undefined) $(id).value = String(value);
    };
    set("session-preset", last.preset);
    set("session-exoskeleton", last.exoskeleton);
    set("session-controller", last.controller?.kind);
    syncWeightInputs();
    set("session-alpha", last.alpha);
    set("session-beta", last.beta);
    set("session-speed", last.speed_kmh);
    set("session-duration", last.duration_s);
    if (state.user?.role === "researcher" || state.user?.role === "admin") {
      sessionParams.set(controllerParamsOf(last.controller));
    }
    $("repeat-status").textContent = `Settings of session ${last.id} filled in: check them, then create the session.`;
  }),
);
