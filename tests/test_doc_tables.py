"""The docs' tables of numbers are what the code gives now: each is recomputed
(``tests/doctables.py``) and compared with the committed one within its stated tolerance. A
change that moves a number fails here until ``make docs-tables`` is run and the prose around
the table is read again."""

from __future__ import annotations

import pytest

from tests import paths
from tests.doctables import SKIP, TABLES, Table, block, differences, render
from tests.paths import REPO

QUICK = [t for t in TABLES if t.quick == "all"]
PARTIAL = [t for t in TABLES if t.quick != "all"]


def _check(table: Table, full: bool) -> None:
    if table.needs_holdout and not paths.HOLDOUT.is_dir():
        pytest.skip(f"no holdout trials at {paths.HOLDOUT}")
    committed = block((REPO / table.page).read_text(encoding="utf-8"), table.name)
    problems = differences(committed, render(table, full), table.rel_tol)
    assert not problems, (
        f"{table.page}, table {table.name!r} differs from a fresh run (make docs-tables):\n"
        + "\n".join(problems[:20])
    )


@pytest.mark.parametrize("table", QUICK, ids=lambda t: t.name)
def test_the_table_is_what_the_code_gives(table: Table) -> None:
    _check(table, full=True)


@pytest.mark.parametrize("table", PARTIAL, ids=lambda t: t.name)
def test_the_long_tables_labels_are_what_the_code_writes(table: Table) -> None:
    _check(table, full=False)


@pytest.mark.study
@pytest.mark.parametrize("table", PARTIAL, ids=lambda t: t.name)
def test_the_long_table_is_what_the_code_gives(table: Table) -> None:
    _check(table, full=True)


def test_a_number_beyond_the_tolerance_or_a_changed_word_is_a_difference() -> None:
    committed = "| knee | 120.24 / 119.67 | ok |\n\nwithin 2.8 %"
    assert differences(committed, "| knee | 120.25 / 119.67 | ok |\n\nwithin 2.8 %", 0.0) == []
    assert differences(committed, "| knee | 120.80 / 119.67 | ok |\n\nwithin 2.8 %", 0.001)
    assert differences(committed, "| knee | 120.24 / 119.67 | ok |\n\nwithin 2.8 ‰", 0.1)
    assert differences(committed, f"| knee | {SKIP} | ok |\n\n{SKIP}", 0.0) == []
    assert differences(committed, "| knee | 120.24 / 119.67 |", 0.5)


def test_every_table_has_its_markers_in_its_page() -> None:
    for table in TABLES:
        text = (REPO / table.page).read_text(encoding="utf-8")
        block(text, table.name)
