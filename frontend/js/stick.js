// A 2D stick figure of the leg in the sagittal plane, from the live frames: what the 3D view
// shows, for a clinic PC whose browser has no graphics hardware (WebGL in software starves
// the page and the telemetry with it). Drawn at most STICK_FPS times a second, and not at
// all while the tab is hidden.

export const STICK_FPS = 15;
/** Segment lengths as shares of the leg (thigh, shank, foot), after Winter's anthropometry. */
const THIGH = 0.245;
const SHANK = 0.246;
const FOOT = 0.11;

/**
 * Joint positions (x forward, y up, hip at the origin, leg length 1) from clinical angles:
 * hip flexion +, knee flexion +, ankle dorsiflexion +, degrees.
 */
export function stickPoints(hipDeg, kneeDeg, ankleDeg) {
  const rad = Math.PI / 180;
  const thigh = (hipDeg ?? 0) * rad; // from the downward vertical, forward positive
  const shank = thigh - (kneeDeg ?? 0) * rad;
  const foot = shank + Math.PI / 2 + (ankleDeg ?? 0) * rad;
  const hip = [0, 0];
  const knee = [hip[0] + THIGH * Math.sin(thigh), hip[1] - THIGH * Math.cos(thigh)];
  const ankle = [knee[0] + SHANK * Math.sin(shank), knee[1] - SHANK * Math.cos(shank)];
  const toe = [ankle[0] + FOOT * Math.sin(foot), ankle[1] - FOOT * Math.cos(foot)];
  return { hip, knee, ankle, toe };
}

export class StickFigure {
  /** @param {HTMLCanvasElement} canvas */
  constructor(canvas) {
    this.canvas = canvas;
    this.frame = null;
    this.drawnAt = 0;
    this.draws = 0;
  }

  onFrame(frame) {
    this.frame = frame;
  }

  /** Called every animation frame; draws at most STICK_FPS times a second. */
  render(now = performance.now()) {
    if (!this.frame || document.hidden || this.canvas.offsetParent === null) return;
    if (now - this.drawnAt < 1000 / STICK_FPS) return;
    this.drawnAt = now;
    this.draws += 1;
    const j = this.frame.joints ?? {};
    const angle = (name, key) => (typeof j[name]?.[key] === "number" ? j[name][key] : null);
    const ctx = this.canvas.getContext("2d");
    const w = this.canvas.width;
    const h = this.canvas.height;
    ctx.clearRect(0, 0, w, h);
    const scale = h * 1.35;
    const origin = [w / 2, h * 0.12];
    const draw = (points, color, width, dash = []) => {
      ctx.strokeStyle = color;
      ctx.lineWidth = width;
      ctx.setLineDash(dash);
      ctx.beginPath();
      for (const [i, p] of [points.hip, points.knee, points.ankle, points.toe].entries()) {
        const x = origin[0] + p[0] * scale;
        const y = origin[1] - p[1] * scale;
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      }
      ctx.stroke();
    };
    draw(stickPoints(angle("hip", "q_ref_deg"), angle("knee", "q_ref_deg"), angle("ankle", "q_ref_deg")), "#8c959f", 3, [6, 4]);
    draw(stickPoints(angle("hip", "q_deg"), angle("knee", "q_deg"), angle("ankle", "q_deg")), "#0b61d8", 5);
    ctx.setLineDash([]);
    ctx.fillStyle = "#1f2328";
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText("leg (blue) · reference (grey, dashed)", 8, h - 8);
  }
}
