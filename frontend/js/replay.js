// A researcher's what-if replay of an ended session from its view: other weights (or another
// controller) on the recorded patient, run as a job on the server (POST
// /api/sessions/{id}/replay, then GET /api/replays/{job} until done). The answer puts the
// predicted figures beside the recorded ones.

import { showError } from "./dom.js";

const POLL_MS = 1000;

/** "rmse knee deg: 4.1 recorded → 3.2 predicted" lines from a replay's metrics. */
export function replayLines(result) {
  const recorded = result?.recorded?.metrics ?? {};
  const predicted = result?.predicted?.metrics ?? {};
  const keys = Object.keys(predicted).filter((k) => typeof predicted[k] === "number");
  if (!keys.length) return [JSON.stringify(result)];
  const n = (v) => (typeof v === "number" ? Number(v.toPrecision(3)).toString() : "–");
  return keys.map((k) => `${k.replace(/_/g, " ")}: ${n(recorded[k])} recorded → ${n(predicted[k])} predicted`);
}

export class ReplayPanel {
  /**
   * @param {import("./api.js").Api} api
   * @param {(id: string) => HTMLElement} byId
   */
  constructor(api, byId) {
    this.api = api;
    this.$ = byId;
    this.sessionId = null;
    this.$("replay-run").addEventListener("click", () => this.run());
  }

  /** The ended session replays are made of (its weights fill the form). */
  setSession(session) {
    if (session?.id === this.sessionId) return;
    this.sessionId = session?.id ?? null;
    this.$("replay-alpha").value = typeof session?.alpha === "number" ? String(session.alpha) : "";
    this.$("replay-beta").value = typeof session?.beta === "number" ? String(session.beta) : "";
    this.$("replay-result").replaceChildren();
    this.$("replay-status").textContent = "";
  }

  async run() {
    const id = this.sessionId;
    showError(this.$("replay-error"), null);
    if (id === null) return;
    const body = {};
    for (const name of ["alpha", "beta"]) {
      const text = this.$(`replay-${name}`).value.trim();
      if (text) body[name] = Number(text);
    }
    this.$("replay-run").disabled = true;
    try {
      let job = await this.api.post(`/sessions/${id}/replay`, body);
      const started = performance.now();
      while (job.state === "queued" || job.state === "running") {
        this.$("replay-status").textContent = `Replaying… ${Math.round((performance.now() - started) / 1000)} s`;
        await new Promise((resolve) => setTimeout(resolve, POLL_MS));
        job = await this.api.get(`/replays/${job.id}`);
      }
      if (this.sessionId !== id) return;
      if (job.state !== "done") throw new Error(`The replay failed: ${job.error ?? job.state}`);
      this.$("replay-status").textContent = "Replay done.";
      this.$("replay-result").replaceChildren(
        ...replayLines(job.result).map((line) => Object.assign(document.createElement("li"), { textContent: line })),
      );
    } catch (err) {
      this.$("replay-status").textContent = "";
      showError(this.$("replay-error"), err);
    } finally {
      this.$("replay-run").disabled = false;
    }
  }
}
