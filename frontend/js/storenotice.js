// The store's banner: "Recording suspended: the database is unavailable (since 12:03:41)".
//
// The server answers `GET /api/health` (no login needed) from memory even while its database
// is down; its `store` object says whether the store takes writes (`available`), since when
// it does not (`since`, ISO 8601, UTC) and why (`reason`, the database's own words). The
// banner shows while the store is unavailable and clears when it is back; a server that does
// not answer at all is the connection indicator's business, not this banner's.

/**
 * The banner's text for a health `store` object, or null while the store is available.
 * @param {{available?: boolean, since?: string|null, reason?: string}|undefined} store
 * @param {(date: Date) => string} [clock] formats the start time (local HH:MM:SS)
 * @returns {{text: string, reason: string}|null}
 */
export function storeNotice(store, clock = localTime) {
  if (!store || store.available !== false) return null;
  const since = store.since ? new Date(store.since) : null;
  const when = since && !Number.isNaN(since.getTime()) ? ` (since ${clock(since)})` : "";
  return {
    text: `Recording suspended: the database is unavailable${when}`,
    reason: store.reason ? `The database says: ${store.reason}. Assistance and the e-stop work; what cannot be stored is kept or counted.` : "",
  };
}

/** @param {Date} date */
function localTime(date) {
  return date.toLocaleTimeString([], { hour: "2-digit", minute: "2-digit", second: "2-digit", hour12: false });
}

/**
 * Poll the health endpoint and keep the banner `element` in step with the store.
 * @param {HTMLElement|null} element the banner (hidden while the store is available)
 * @param {{intervalMs?: number, url?: string}} [options]
 * @returns {() => void} stops the polling
 */
export function watchStore(element, { intervalMs = 2000, url = "/api/health" } = {}) {
  if (!element) return () => {};
  const show = (notice) => {
    if (!notice) {
      element.hidden = true;
      return;
    }
    const text = `${notice.text}${notice.reason ? `\n${notice.reason}` : ""}`;
    if (element.textContent !== text) element.textContent = text;
    element.hidden = false;
  };
  const poll = () => {
    fetch(url, { cache: "no-store" })
      .then((r) => (r.ok ? r.json() : null))
      .then((body) => {
        if (body) show(storeNotice(body.store));
      })
      .catch(() => {}); // the server itself is unreachable: the connection shows it
  };
  poll();
  const timer = setInterval(poll, intervalMs);
  return () => clearInterval(timer);
}
