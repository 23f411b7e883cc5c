// Which message may set the safety badge: the newest by the loop's own tick count.
//
// The badge hears from three roads that do not keep each other's order: the stream's frames
// (`loop_tick`), the REST poll's `live` block (`tick`) and the e-stop's reply (the tick its
// loop acknowledged the press at, `acknowledged[session].tick`). A poll sent just before a
// press can be answered after the e-stop's reply and after the frames that say "estop"; a
// frame of an older status can arrive after a newer one. Taken in arrival order, such a
// message put "ok" back on a badge that had said "estop". Each message is taken only if its
// tick is not older than the newest one already shown, so an older "ok" can never undo a
// stop. All three ticks are the same counter (the status the loop writes after every tick).

export class SafetyClock {
  constructor() {
    this.reset();
  }

  /** Forget the ticks seen (another session, whose loop counts from zero). */
  reset() {
    /** @type {number} the loop tick of the newest state shown */
    this.newest = -Infinity;
  }

  /**
   * Whether a message stamped `tick` may set the badge (it is not older than the newest
   * shown); taking it makes it the newest. A message without a tick (a server before
   * `loop_tick`) cannot be ordered and is taken, as before.
   */
  take(tick) {
    if (typeof tick !== "number" || !Number.isFinite(tick)) return true;
    if (tick < this.newest) return false;
    this.newest = tick;
    return true;
  }

  /**
   * The e-stop's reply: its loop acted on the press at tick `ackTick`, so every status
   * stamped `ackTick` or earlier was read before it (the status after that tick is stamped
   * `ackTick + 1`) and may no longer set the badge. False for a reply older than the state
   * shown (a reset came since): it changes nothing.
   */
  stoppedAt(ackTick) {
    if (typeof ackTick !== "number" || !Number.isFinite(ackTick)) return false;
    return this.take(ackTick + 1);
  }
}
