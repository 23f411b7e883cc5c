// REST client of the exotutor backend: bearer token, JSON bodies, readable errors.
//
// Every call carries `Authorization: Bearer <token>`; a 401 calls `onUnauthorized` (the app
// shows the login form again) before the error is thrown, so no caller has to check for it.

/** An HTTP error from the backend, with the server's message made readable. */
export class ApiError extends Error {
  /**
   * @param {number} status HTTP status (0: the request never reached the server)
   * @param {unknown} detail the body's `detail` (string, list of {loc, msg}, or anything)
   */
  constructor(status, detail) {
    super(formatDetail(detail) || `HTTP ${status}`);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
    /** true when the client already dealt with it (a 401 that showed the login form) */
    this.handled = false;
  }
}

/**
 * Turn a FastAPI `detail` into text a therapist can read.
 *
 * Our own errors are a string naming the field and the range; pydantic's 422 is a list of
 * `{loc: ["body", "alpha"], msg: "..."}`, shown one line per field as `alpha: msg`.
 * @param {unknown} detail
 * @returns {string}
 */
export function formatDetail(detail) {
  if (detail === null || detail === undefined) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) {
    return detail
      .map((item) => {
        if (item && typeof item === "object" && "msg" in item) {
          const loc = Array.isArray(item.loc)
            ? item.loc.filter((part) => part !== "body" && part !== "query").join(".")
            : "";
          return loc ? `${loc}: ${item.msg}` : String(item.msg);
        }
        return typeof item === "string" ? item : JSON.stringify(item);
      })
      .join("\n");
  }
  if (typeof detail === "object" && "msg" in detail) return String(detail.msg);
  return JSON.stringify(detail);
}

export class Api {
  /**
   * @param {{onUnauthorized?: () => void, base?: string}} options `base`: URL prefix of the API
   */
  constructor({ onUnauthorized = () => {}, base = "/api" } = {}) {
    this.base = base;
    this.onUnauthorized = onUnauthorized;
    /** @type {string | null} */
    this.token = null;
  }

  /**
   * One request; resolves to the parsed JSON body (or the raw Response when `raw`).
   * @param {string} method
   * @param {string} path below the API base, e.g. "/patients"
   * @param {{json?: unknown, form?: Record<string, string>, raw?: boolean, auth?: boolean}} [options]
   */
  async request(method, path, { json, form, raw = false, auth = true } = {}) {
    const headers = { Accept: raw ? "*/*" : "application/json" };
    if (auth && this.token) headers.Authorization = `Bearer ${this.token}`;
    let body;
    if (json !== undefined) {
      headers["Content-Type"] = "application/json";
      body = JSON.stringify(json);
    } else if (form !== undefined) {
      body = new URLSearchParams(form);
    }
    let response;
    try {
      response = await fetch(this.base + path, { method, headers, body });
    } catch (err) {
      throw new ApiError(0, `Server unreachable (${err.message})`);
    }
    if (!response.ok) {
      let detail = `${response.status} ${response.statusText}`;
      try {
        const payload = await response.json();
        if (payload && typeof payload === "object" && "detail" in payload) detail = payload.detail;
      } catch {
        // not JSON: keep the status line
      }
      const error = new ApiError(response.status, detail);
      if (response.status === 401 && auth) {
        error.handled = true; // the login form is shown: callers need not report it
        this.onUnauthorized();
      }
      throw error;
    }
    if (raw) return response;
    if (response.status === 204) return null;
    const text = await response.text();
    return text ? JSON.parse(text) : null;
  }

  get(path) {
    return this.request("GET", path);
  }

  post(path, json) {
    return this.request("POST", path, { json });
  }

  patch(path, json) {
    return this.request("PATCH", path, { json });
  }

  /**
   * OAuth2 password flow; keeps the token for every later call.
   * @returns {Promise<{access_token: string, token_type: string, expires_in: number, username: string, role: string}>}
   */
  async login(username, password) {
    const reply = await this.request("POST", "/auth/token", {
      form: { username, password },
      auth: false,
    });
    this.token = reply.access_token;
    return reply;
  }

  /**
   * A file behind the bearer token (a plain link cannot send the header): fetch it as a blob.
   * @returns {Promise<{blob: Blob, filename: string | null}>}
   */
  async download(path) {
    const response = await this.request("GET", path, { raw: true });
    const disposition = response.headers.get("Content-Disposition") || "";
    const match = /filename\*?=(?:UTF-8'')?"?([^";]+)"?/i.exec(disposition);
    return { blob: await response.blob(), filename: match ? decodeURIComponent(match[1]) : null };
  }
}
