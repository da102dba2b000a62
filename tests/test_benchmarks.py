"""The pure pieces of the benchmark scripts (the measurements themselves run on a GPU)."""

from __future__ import annotations

import pytest

from benchmarks import side_by_side as sbs


def test_first_time_is_the_first_point_at_or_above_the_level():
    curve = [(10.0, 0.1), (20.0, 0.5), (30.0, 0.4), (40.0, 0.9)]
    assert sbs.first_time(curve, 0.5) == 20.0
    assert sbs.first_time(curve, 0.45) == 20.0
    assert sbs.first_time(curve, 0.9) == 40.0
    assert sbs.first_time(curve, 0.95) is None


def test_median_curve_is_per_evaluation_index_timed_by_the_slowest_seed():
    seeds = [
        [(10.0, 0.0), (20.0, 0.2), (30.0, 0.9)],
        [(11.0, 0.1), (21.0, 0.6)],
        [(9.0, 0.4), (19.0, 0.4), (29.0, 0.5)],
    ]
    assert sbs.median_curve(seeds) == [(11.0, 0.1), (21.0, 0.4)]


def test_compare_reports_levels_either_side_reached_and_the_best_common_one():
    ours = [(5.0, 0.3), (10.0, 0.96)]
    sb3 = [(100.0, 0.1), (200.0, 0.5556)]
    rows = {r["level"]: r for r in sbs.compare(ours, sb3, levels=(0.2, 0.5, 0.95, 0.99))}
    assert set(rows) == {0.2, 0.5, 0.555, 0.95}  # 0.99: neither; 0.555: rounded *down*
    assert rows[0.2] == {"level": 0.2, "ours_s": 5.0, "sb3_s": 200.0, "sb3_over_ours": 40.0}
    assert rows[0.555]["sb3_s"] == 200.0 and rows[0.555]["ours_s"] == 10.0
    assert rows[0.95]["sb3_s"] is None and rows[0.95]["sb3_over_ours"] is None


def test_the_side_by_side_cli_splits_its_arguments_from_train_py_s():
    args, train_argv = sbs._args(["--sb3-seeds", "2", "--out", "/tmp/o", "--", "--env", "X"])
    assert args.sb3_seeds == 2 and train_argv == ["--env", "X", "--out", "/tmp/o"]
    with pytest.raises(SystemExit):
        sbs._args(["--", "--env", "X", "--out", "/tmp/o"])
    with pytest.raises(SystemExit):
        sbs._args(["--sb3-seeds", "0"])
