"""How a number reads on a page: the one formatter of the reports, the summary and the PDFs.

A missing value (None, NaN, an infinity) reads :data:`MISSING` everywhere, as on the dashboard
(``frontend/js/format.js``), so a reader learns one mark for "not measured".
"""

from __future__ import annotations

import math

MISSING = "–"
"""What a missing value reads as (an en dash, the dashboard's mark too)."""


def format_number(value: float | None, digits: int = 3, unit: str = "") -> str:
    """``value`` with ``digits`` significant digits (whole above 10⁴), then ``unit``.

    Args:
        value: the number; None or non-finite reads :data:`MISSING` (without the unit).
        digits: significant digits below 10⁴.
        unit: appended after a space when given.
    """
    if value is None or not math.isfinite(value):
        return MISSING
    text = f"{value:.{digits}g}" if abs(value) < 1e4 else f"{value:.0f}"
    return f"{text} {unit}".strip()
