// How a number reads on the dashboard: the one formatter of readouts, chart axes, tables and
// messages. A missing value (null, NaN, an infinity) reads MISSING everywhere, as in the
// server's reports (sessions/formatting.py), so a reader learns one mark for "not measured".

/** What a missing value reads as. */
export const MISSING = "–";

/** Short text for a tick or a readout: 3 significant digits, no exponent for usual values. */
export function formatNumber(value, digits = 3) {
  if (value === null || value === undefined || !Number.isFinite(value)) return MISSING;
  if (value === 0) return "0";
  const magnitude = Math.abs(value);
  if (magnitude >= 1e6 || magnitude < 1e-3) return value.toExponential(digits - 1);
  return String(Number(value.toPrecision(digits)));
}
