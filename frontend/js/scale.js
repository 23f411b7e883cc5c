// Slider positions ↔ values. α spans three decades for a therapist (1e2–1e5): a linear
// slider would spend 99 % of its travel above 1e3, so a range over two decades or more is
// mapped logarithmically. A wide range from 0 (a researcher's [0, 1e9]) is mapped
// logarithmically over its top LOG_DECADES decades, with the leftmost position exactly 0. The slider itself
// runs 0…STEPS in integer steps.

export const STEPS = 1000;
const LOG_DECADES = 12;

/**
 * @param {[number, number]} range allowed [lo, hi]
 * @returns {{log: boolean, toSlider: (v: number) => number, fromSlider: (s: number) => number}}
 */
export function sliderScale([lo, hi]) {
  const floor = lo > 0 ? lo : hi * 10 ** -LOG_DECADES;
  const log = lo > 0 ? hi / lo >= 100 : lo === 0 && hi >= 1e4;
  const a = log ? Math.log10(floor) : lo;
  const b = log ? Math.log10(hi) : hi;
  const clamp = (v) => Math.min(hi, Math.max(lo, v));
  const position = (v) => (log ? Math.log10(Math.max(floor, clamp(v))) : clamp(v));
  return {
    log,
    toSlider: (v) => (log && v < floor ? 0 : Math.round(((position(v) - a) / (b - a || 1)) * STEPS)),
    // three significant digits: a therapist reads and writes "1.5e3", not 1496.2357
    fromSlider: (s) => {
      const step = Math.min(STEPS, Math.max(0, s));
      if (log && step === 0) return lo;
      const x = a + (step / STEPS) * (b - a);
      return clamp(Number((log ? 10 ** x : x).toPrecision(3)));
    },
  };
}
