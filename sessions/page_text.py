"""Text that fits its place on a report page: measured, then wrapped or shortened.

matplotlib draws a string wherever it is told, however long: a long end reason ran into the
next column of the clinical report's header and a long caption out of its box. Every string
of a report page whose length depends on the data goes through :func:`fit` (one line,
shortened with an ellipsis) or :func:`wrap` (lines no wider than the room), both measured
with the font the page uses (widths in points, the PDF's own unit), never by a character
count. ``tests/sessions/test_report_layout.py`` checks the result from the PDF's text
positions.
"""

from __future__ import annotations

from functools import lru_cache

POINTS_PER_INCH = 72.0
ELLIPSIS = "…"


@lru_cache(maxsize=4096)
def text_width_pt(text: str, fontsize: float, weight: str = "normal") -> float:
    """The width of one line of ``text`` in points, in matplotlib's default font."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import text_to_path

    prop = FontProperties(size=fontsize, weight=weight)
    width, _h, _d = text_to_path.get_text_width_height_descent(text, prop, ismath=False)
    return float(width)


def fit(text: str, width_pt: float, fontsize: float, weight: str = "normal") -> str:
    """``text`` on one line no wider than ``width_pt``: whole, or cut at a word (a character
    where one word is too long) and ended with an ellipsis."""
    if text_width_pt(text, fontsize, weight) <= width_pt:
        return text
    words = text.split(" ")
    while len(words) > 1:
        words.pop()
        candidate = " ".join(words).rstrip(" ,;:(") + ELLIPSIS
        if text_width_pt(candidate, fontsize, weight) <= width_pt:
            return candidate
    word = words[0] if words else ""
    while word and text_width_pt(word + ELLIPSIS, fontsize, weight) > width_pt:
        word = word[:-1]
    return word + ELLIPSIS


def wrap(
    text: str, width_pt: float, fontsize: float, weight: str = "normal", max_lines: int = 0
) -> list[str]:
    """``text`` as lines no wider than ``width_pt`` (its own line breaks kept); with
    ``max_lines`` the last line kept is :func:`fit` with an ellipsis when more would follow."""
    lines: list[str] = []
    for paragraph in text.split("\n"):
        line = ""
        for word in paragraph.split(" "):
            candidate = f"{line} {word}" if line else word
            if not line or text_width_pt(candidate, fontsize, weight) <= width_pt:
                line = candidate
            else:
                lines.append(line)
                line = word
        lines.append(fit(line, width_pt, fontsize, weight))
    if max_lines and len(lines) > max_lines:
        last = fit(lines[max_lines - 1] + " " + ELLIPSIS, width_pt, fontsize, weight)
        lines = [*lines[: max_lines - 1], last]
    return [fit(line, width_pt, fontsize, weight) for line in lines]
