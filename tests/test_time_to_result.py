"""benchmarks/time_to_result.py's reading of a run's curves."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from time_to_result import first_at, median_of, settled_at, side  # noqa: E402

CURVE = [[100, -200.0], [2000, -70.0], [4000, -90.0], [6000, -67.0], [8000, -66.0]]
WALLS = [5.0, 40.0, 80.0, 120.0, 160.0]


def test_first_and_settled_points_of_a_curve():
    assert first_at(CURVE, WALLS, -68) == [6000, 120.0]
    assert first_at(CURVE, WALLS, -75) == [2000, 40.0]
    assert settled_at(CURVE, WALLS, -75) == [6000, 120.0]  # it fell back to -90 at 4000
    assert settled_at(CURVE, WALLS, -66) == [8000, 160.0]  # the last point, at the target
    assert first_at(CURVE, WALLS, -60) is None and settled_at(CURVE, WALLS, -60) is None
    dropped = [*CURVE, [10_000, -80.0]]
    assert first_at(dropped, [*WALLS, 200.0], -68) == [6000, 120.0]
    assert settled_at(dropped, [*WALLS, 200.0], -68) is None  # below the target at the end


def test_median_counts_a_missing_point_as_infinitely_late():
    assert median_of([[1, 10.0], [2, 30.0], None], 1) == 30.0
    assert median_of([[1, 10.0], None, None], 1) is None
    assert median_of([[1, 10.0], [3, 20.0], None, None], 0) is None  # inf and 3: not a number
    assert median_of([[1, 10.0], [3, 20.0], [5, 1.0], None], 0) == 4.0


def test_side_reads_each_summary():
    summary = {
        "eval_curve": CURVE,
        "eval_wall_curve": [[t, w] for (t, _), w in zip(CURVE, WALLS)],
        "wall_seconds": 170.0,
        "final_eval_return": -66.0,
    }
    never = {**summary, "eval_curve": [[t, -200.0] for t, _ in CURVE]}
    s = side([summary, summary, never], -68)
    assert s["reached"] == 2 and s["settled_count"] == 2
    assert s["settled_median_timesteps"] == 6000 and s["settled_median_seconds"] == 120.0
    assert s["first"][2] is None and s["run_median_seconds"] == 170.0


def test_a_side_run_before_wall_clocks_were_recorded_keeps_its_timesteps_only():
    timed = {"eval_curve": CURVE, "eval_wall_curve": [[t, w] for (t, _), w in zip(CURVE, WALLS)]}
    untimed = {"eval_curve": CURVE, "wall_seconds": 170.0, "final_eval_return": -66.0}
    s = side([untimed, untimed, {**untimed, **timed}], -68)  # one run without them: none are used
    assert s["wall_clock"] is False and s["reached"] == 3
    assert s["first"][0] == [6000, None] and s["first"][2] == [6000, None]
    assert s["settled_median_timesteps"] == 6000 and s["settled_median_seconds"] is None
    assert side([{**untimed, **timed}], -68)["wall_clock"] is True
