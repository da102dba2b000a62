"""`jaxher reproduce dtgsh-table1 --smoke`: the HandManipulateEggFull column on a CPU.

Slow: MJX's Hand physics costs seconds an env step on a CPU (-m slow runs it).
"""

from __future__ import annotations

import pytest
from test_reproduce import _smoke_column


@pytest.mark.slow  # a Hand smoke epoch runs for minutes on a CPU: ~20 min for the column
def test_the_egg_column_runs_at_toy_sizes(tmp_path):
    table, _ = _smoke_column(tmp_path, "HandManipulateEggFull")
    assert table["experiment"] == "dtgsh-table1"
