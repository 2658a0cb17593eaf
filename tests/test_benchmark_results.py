"""Benchmarks' shared results files: invocations side by side lose none of each other's rows."""

import json
import subprocess
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"

# Archives ROWS runs one at a time, each a read, update and write of the whole file, as a
# learning_curves.py invocation does after each finished run.
WRITER = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
import learning_curves
learning_curves.ARCHIVE = Path(sys.argv[2])
for i in range(int(sys.argv[4])):
    learning_curves.archive({f"{sys.argv[3]}/run{i}": {"seed": i, "pad": "x" * 20000}})
"""


def test_two_invocations_archiving_side_by_side_keep_every_run(tmp_path):
    archive, rows = tmp_path / "runs.json", 60
    writers = [
        subprocess.Popen([sys.executable, "-c", WRITER, str(BENCHMARKS), str(archive), side, str(rows)])
        for side in ("r3l", "base")
    ]
    assert [w.wait(timeout=300) for w in writers] == [0, 0]
    runs = json.loads(archive.read_text())["runs"]
    assert sorted(runs) == sorted(f"{side}/run{i}" for side in ("r3l", "base") for i in range(rows))


def test_partial_report_compares_the_finished_runs_and_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import learning_curves

    archive = tmp_path / "runs.json"
    monkeypatch.setattr(learning_curves, "ARCHIVE", archive)
    monkeypatch.setattr(learning_curves, "RUNS", tmp_path / "runs")
    monkeypatch.setattr(learning_curves, "STORED", tmp_path / "stored.json")

    def curve(*returns):
        return {"eval_curve": [[t * 1000, r] for t, r in enumerate(returns, 1)]}

    # Two of three R3L runs and one of three baseline runs are in; R3L's median falls to
    # the baseline's at 3000 timesteps in the second case.
    for r3l_second in ((-20, -30, -25, -10), (-20, -30, -50, -10)):
        learning_curves.archive(
            {
                "ReacherSparse-v0/r3l-ddpg-x-4k-seed0": curve(-10, -20, -30, -5),
                "ReacherSparse-v0/r3l-ddpg-x-4k-seed1": curve(*r3l_second),
                "ReacherSparse-v0/ddpg-x-4k-seed2": curve(-40, -40, -40, -40),
            }
        )
        argv = ["learning_curves.py", "--tasks", "r3l/ReacherSparse-v0", "--algos", "ddpg", "--budget", "4000"]
        argv += ["--seeds", "3", "--points", "5", "--label", "x", "--partial"]
        argv += ["--r3l-config", "configs/reacher-ddpg.toml", "--base-config", "configs/reacher-ddpg.toml"]
        monkeypatch.setattr(sys, "argv", argv)
        monkeypatch.chdir(BENCHMARKS.parent)
        learning_curves.main()
        out = capsys.readouterr().out
        assert "r3l-ddpg 2 of 3, ddpg 1 of 3 runs finished" in out
        above = r3l_second[2] == -25
        assert f"median above at every point {above}, lower quartile {above}" in out
        assert "      3000       -27.5    -40.0" in out if above else "      3000       -40.0    -40.0" in out
    assert not (tmp_path / "stored.json").exists() and not (tmp_path / "runs").exists()


def test_adopt_archives_a_screen_only_when_it_ran_the_jobs_settings(tmp_path, monkeypatch, capsys):
    import dataclasses

    import pytest

    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import learning_curves

    from r3l_torchrl.explore.config import FORMAT

    monkeypatch.setattr(learning_curves, "ARCHIVE", tmp_path / "runs.json")
    monkeypatch.setattr(learning_curves, "RUNS", tmp_path / "runs")
    monkeypatch.chdir(BENCHMARKS.parent)
    config = "configs/reacher-ddpg.toml"
    argv = ["learning_curves.py", "--tasks", "r3l/ReacherSparse-v0", "--algos", "ddpg", "--budget", "4000"]
    argv += ["--seeds", "2", "--label", "x", "--r3l-config", config, "--base-config", config, "--adopt"]

    def screen(name, seed=1, **changes):
        """A finished `r3l train --out` folder of the baseline's job with this seed."""
        job = learning_curves.Job("r3l/ReacherSparse-v0", "ddpg", "base", seed, 4000, config, label="x")
        cfg = learning_curves.job_config(job)
        folder = tmp_path / "screen" / name
        folder.mkdir(parents=True)
        saved = dataclasses.asdict(dataclasses.replace(cfg, out=str(folder), wandb="offline", **changes))
        (folder / "config.json").write_text(json.dumps({"format": FORMAT, **saved}))
        (folder / "summary.json").write_text(json.dumps({"final_eval_return": -33.0, "name": name}))
        return str(folder)

    def adopt(*folders):
        monkeypatch.setattr(sys, "argv", argv + list(folders))
        learning_curves.main()
        return capsys.readouterr().out

    good, other = screen("good"), screen("other", n_demos=3)
    for folders, message in (
        ([good, other], r"other: not the job's settings: n_demos 3 \(the job's 10\)"),
        ([screen("seed5", seed=5)], "runs no ddpg job on r3l/ReacherSparse-v0 with seed 5 and budget 4000"),
        ([str(tmp_path / "screen")], "no summary.json"),
    ):
        with pytest.raises(SystemExit, match=message):
            adopt(*folders)
        assert not (tmp_path / "runs.json").exists()  # one bad folder: none archived
    assert "adopted as ReacherSparse-v0/ddpg-x-4k-seed1" in adopt(good)
    assert learning_curves.archived_runs()["ReacherSparse-v0/ddpg-x-4k-seed1"]["name"] == "good"
    assert "already finished" in adopt(screen("again"))
    assert learning_curves.archived_runs()["ReacherSparse-v0/ddpg-x-4k-seed1"]["name"] == "good"
