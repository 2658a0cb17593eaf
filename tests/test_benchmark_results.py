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
