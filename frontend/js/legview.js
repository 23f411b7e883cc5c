// The leg view: opt-in per screen, never on by itself.
//
// The 3D view (viser, in an iframe) draws with WebGL. On a clinic PC without graphics
// hardware the browser renders WebGL in software, which took the whole page (and the
// telemetry socket) down to 8 frames/s. So: the view is off until someone asks for it on
// this screen; where WebGL is software-rendered (or missing) it is a 2D stick figure drawn
// from the telemetry at 15 frames/s instead (the 3D view stays one click away); and either
// is unloaded while the tab is hidden.

import { byTestId } from "./dom.js";
import { StickFigure } from "./stick.js";

const CHOICE_KEY = "exotutor.legview";
const SOFTWARE = /swiftshader|llvmpipe|softpipe|software|basic render|mesa offscreen/i;

/** The WebGL renderer's name, "" without WebGL; and whether it is software. */
export function webglRenderer() {
  try {
    const canvas = document.createElement("canvas");
    const gl = canvas.getContext("webgl2") || canvas.getContext("webgl");
    if (!gl) return { name: "", software: true };
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = String(info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
    gl.getExtension("WEBGL_lose_context")?.loseContext();
    return { name, software: SOFTWARE.test(name) };
  } catch {
    return { name: "", software: true };
  }
}

export class LegView {
  /** @param {{get: (path: string) => Promise<any>}} api */
  constructor(api, root = document) {
    this.api = api;
    this.box = byTestId("viewer-box", root);
    this.frameEl = byTestId("viewer", root);
    this.canvas = byTestId("stick-figure", root);
    this.note = byTestId("viewer-note", root);
    this.toggle = byTestId("viewer-toggle", root);
    this.force3d = byTestId("viewer-3d-anyway", root);
    this.stick = new StickFigure(this.canvas);
    /** "off" | "3d" | "2d" */
    this.mode = "off";
    this.url = null;
    this.toggle.addEventListener("click", () => (this.mode === "off" ? this.show() : this.hide()));
    this.force3d.addEventListener("click", () => this.show({ force3d: true }));
    document.addEventListener("visibilitychange", () => this.followVisibility());
    const remembered = sessionStorage.getItem(CHOICE_KEY);
    this.render3d();
    if (remembered === "3d" || remembered === "2d") this.show({ force3d: remembered === "3d" });
  }

  async show({ force3d = false } = {}) {
    const gl = webglRenderer();
    let reply = null;
    try {
      reply = await this.api.get("/viewer");
    } catch {
      reply = null;
    }
    this.url = reply?.enabled && reply.url ? reply.url : null;
    const want3d = this.url && (force3d || !gl.software);
    this.mode = want3d ? "3d" : "2d";
    sessionStorage.setItem(CHOICE_KEY, this.mode);
    this.note.textContent = want3d
      ? "3D view (drawn by this computer's graphics hardware)."
      : this.url
        ? "This computer has no graphics hardware for the 3D view: a 2D stick figure from the live angles instead."
        : "The 3D view is off on this server: a 2D stick figure from the live angles.";
    this.note.title = gl.name ? `graphics: ${gl.name}` : "graphics: no WebGL"; // for a technician
    this.force3d.hidden = want3d || !this.url;
    this.render3d();
  }

  hide() {
    this.mode = "off";
    sessionStorage.setItem(CHOICE_KEY, "off");
    this.render3d();
  }

  /** Load the iframe only while the 3D view is chosen and the tab is visible. */
  render3d() {
    const on3d = this.mode === "3d" && !document.hidden && this.url;
    const src = on3d ? this.url : "about:blank";
    if (this.frameEl.getAttribute("src") !== src) this.frameEl.setAttribute("src", src);
    this.frameEl.hidden = this.mode !== "3d";
    this.canvas.hidden = this.mode !== "2d";
    this.note.hidden = this.mode === "off";
    this.box.dataset.mode = this.mode;
    this.toggle.textContent = this.mode === "off" ? "Show the leg" : "Hide the leg";
    this.toggle.setAttribute("aria-pressed", String(this.mode !== "off"));
    if (this.mode === "off") this.force3d.hidden = true;
  }

  followVisibility() {
    this.render3d();
  }

  onFrame(frame) {
    if (this.mode === "2d") this.stick.onFrame(frame);
  }

  render() {
    if (this.mode === "2d") this.stick.render();
  }
}
