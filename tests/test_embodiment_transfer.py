"""benchmarks/embodiment_transfer.py end to end: ``--smoke`` (every phase of every row: real robosuite generation
with robot masks, real training, pretraining on a mixture and ``TrainConfig.init``, real closed-loop evaluation)
in a temporary --work through a subprocess, then again to check that every phase is reused; the table's parts
(Wilson intervals, the rows' order, --only, cells not run) and the one-line refusals."""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
sys.path.insert(0, str(BENCH))

import embodiment_transfer_table as et  # noqa: E402

needs_robosuite = pytest.mark.skipif(importlib.util.find_spec("robosuite") is None, reason="needs the robosuite extra")


def bench(*args: str, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, str(BENCH / "embodiment_transfer.py"), *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )


def test_wilson_intervals():
    """The 95 % Wilson interval: the docs' values, centred inside [0, 1], narrower with more episodes."""
    pct = lambda k, n: tuple(round(100 * x) for x in et.wilson(k, n))  # noqa: E731
    assert pct(17, 20) == (64, 95) and pct(14, 20) == (48, 85) and pct(0, 20) == (0, 16) and pct(5, 20) == (11, 47)
    assert pct(20, 20) == (84, 100) and et.wilson(0, 0) == (0.0, 1.0)
    for k, n in ((0, 50), (25, 50), (49, 50), (3, 7)):
        lo, hi = et.wilson(k, n)
        assert 0 <= lo <= k / n <= hi <= 1
        lo4, hi4 = et.wilson(4 * k, 4 * n)
        assert hi4 - lo4 < hi - lo
    assert et.cell_text(None, 50) == "not run"
    assert et.cell_text({"successes_by_episode": [True] * 17 + [False] * 3}, 20) == "17/20 (64-95 %)"
    assert et.cell_text({"successes_by_episode": [True, False]}, 50) == "1/2 (9-91 %), 2 of 50 run"


def test_rows_run_in_priority_order_and_only_selects():
    """ours before be, ee/ce last; the masked rows first, today's unmasked UR5e-only row last in its space."""
    keys = [r.key for r in et.rows(["none", "arm"], ["Panda", "IIWA"])]
    assert keys == [
        "ours/ur5e-arm",
        "ours/pretrain-arm",
        "ours/pretrain",
        "ours/ur5e",
        "be/ur5e-arm",
        "be/pretrain-arm",
        "be/pretrain",
        "be/ur5e",
        "ee/best",
        "ce/best",
    ]
    assert [r.key for r in et.rows(["none"], [])] == ["ours/ur5e", "be/ur5e", "ee/best", "ce/best"]
    assert [r.key for r in et.rows(["none", "arm"], ["Panda"], "*/pretrain-arm,ee/*")] == [
        "ours/pretrain-arm",
        "be/pretrain-arm",
        "ee/best",
    ]
    for variant in et.variants(["none", "arm", "robot"], ["Panda"]):
        assert et.Variant.parse(variant.name) == variant


def test_train_md_has_the_table_section(tmp_path):
    """--write-docs rewrites the section between the markers of docs/train.md (and only it)."""
    doc = tmp_path / "train.md"
    doc.write_text((ROOT / "docs" / "train.md").read_text())
    et.write_train_md(doc, "| a | b |", "python benchmarks/embodiment_transfer.py --work W")
    text = doc.read_text()
    assert text.count(et.TABLE_BEGIN) == 1 and "| a | b |" in text
    before = (ROOT / "docs" / "train.md").read_text()
    assert before.split(et.TABLE_BEGIN)[0] == text.split(et.TABLE_BEGIN)[0]
    assert before.split(et.TABLE_END)[1] == text.split(et.TABLE_END)[1]


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--target", "UR5e"], "--target UR5e: expected an arm that is neither UR5e nor in --pretrain-robots"),
        (["--target", "Panda"], "--target Panda: expected an arm that is neither UR5e nor in --pretrain-robots"),
        (["--target", "Fanuc"], "robot 'Fanuc': expected one of Panda, UR5e, Kinova3, IIWA, Jaco, Sawyer"),
        (["--pretrain-robots", "Panda,UR5e"], "--pretrain-robots: UR5e is the arm every row is trained on"),
        (["--mask-robot", "none,legs"], "--mask-robot 'none,legs': expected a comma-separated list"),
        (["--only", "xx/*"], "--only 'xx/*': selects no row"),
        (["--best", "pretrained"], "variant 'pretrained': expected ur5e or pretrain"),
    ],
)
def test_refusals(tmp_path, args, expected):
    import embodiment_transfer

    from e2data.errors import E2DataError

    options = embodiment_transfer.parser().parse_args(["--work", str(tmp_path / "w"), *args])
    with pytest.raises(E2DataError, match=re.escape(expected)):
        embodiment_transfer.check(options)


def test_a_refusal_is_one_line_before_any_work(tmp_path):
    done = bench("--work", str(tmp_path / "w"), "--target", "UR5e", timeout=120)
    assert done.returncode != 0 and not (tmp_path / "w").exists()
    assert done.stderr.strip() == (
        "embodiment_transfer: --target UR5e: expected an arm that is neither UR5e nor in --pretrain-robots"
    )


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    work = tmp_path_factory.mktemp("et") / "work"
    first = bench("--work", str(work), "--smoke", "--jobs", "2")
    assert first.returncode == 0, first.stderr[-3000:]
    return work, first


@pytest.mark.slow
@pytest.mark.robosuite
@needs_robosuite
def test_smoke_runs_every_phase_of_every_row_and_resumes(smoke):
    work, first = smoke
    summary = json.loads((work / "summary.json").read_text())
    args = summary["args"]
    pool = et.pool_of(args)
    assert len(pool) == 2 and summary["best"]["variant"] in [v.name for v in et.variants(["none", "arm"], pool)]
    for robot in ["UR5e", *pool, args["target"]]:
        info = summary["data"][robot]
        assert info["episodes"] >= 1 and info["masks"] is True
    assert len(summary["rows"]) == 10
    for key, row in summary["rows"].items():
        assert set(row["cells"]) == {c for c, _, _ in et.CELLS}, key
        for cell in row["cells"].values():
            assert cell["episodes"] == 1 and len(cell["successes_by_episode"]) == 1
        phases = {"train", "finetune", *row["cells"]} | ({"pretrain"} if "pretrain" in row["variant"] else set())
        assert set(row["phases"]) == phases, key
        assert all(p["cpu_s"] >= 0 and p["wall_s"] > 0 for p in row["phases"].values())
    table = (work / "table.md").read_text()
    assert "not run" not in table and table.count("| ours |") == 4 and table.count("| ee |") == 1
    # a masked row trained and evaluated with its mask; a pretrained row started from its pretraining
    config = json.loads((work / "run-ours-pretrain-arm" / "config.json").read_text())
    assert config["data"]["mask_robot"] == "arm" and config["init"]["from"].endswith("pretrain-ours-arm")
    assert len(config["data"]["stores"]) == 1
    pretrain = json.loads((work / "pretrain-ours-arm" / "config.json").read_text())
    assert sorted(Path(s).name for s in pretrain["data"]["stores"]) == sorted(
        f"{r.lower()}.zarr" for r in ["UR5e", *pool]
    )

    results = sorted(work.glob("eval-*/results.json")) + sorted(work.glob("*/bench.json"))
    stamps = {p: p.stat().st_mtime_ns for p in results}
    again = bench("--work", str(work), "--smoke", "--jobs", "2", timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "[start" not in again.stdout  # nothing generated, trained or evaluated again
    assert {p: p.stat().st_mtime_ns for p in results} == stamps
    assert (work / "table.md").read_text() == table

    # --report-only: from summary.json and the artifacts; a cell whose result is gone is "not run"
    gone = work / "eval-be-ur5e-few-shot" / "results.json"
    gone.rename(gone.with_name("moved.json"))
    try:
        shown = bench("--work", str(work), "--report-only", timeout=120)
    finally:
        gone.with_name("moved.json").rename(gone)
    assert shown.returncode == 0, shown.stderr
    row = next(line for line in shown.stdout.splitlines() if line.startswith("| be | UR5e only |"))
    assert row.endswith("| not run |") and row.count("not run") == 1


@pytest.mark.slow
@pytest.mark.robosuite
@needs_robosuite
def test_start_pose_swap_drives_each_arm_to_the_other_arms_start(smoke):
    """benchmarks/embodiment_start_pose.py on the smoke run: each arm starts where the other arm starts at the
    reset of the same episode (Kinova3's EE is about 10 cm from UR5e's), within the settle tolerance."""
    work, _ = smoke
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, str(BENCH / "embodiment_start_pose.py"), "--work", str(work), "--episodes", "1"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    for cell in ("ur5e-from-kinova3", "kinova3-from-ur5e"):
        res = json.loads((work / f"startpose-ours-ur5e-arm-{cell}" / "results.json").read_text())
        assert res["episodes"] == 1 and len(res["successes_by_episode"]) == 1
        (moved_m,) = res["start_offset_m"]
        (settle,) = res["settle_error"]
        assert 0.05 < sum(x * x for x in moved_m) ** 0.5 < 0.2
        assert settle[0] < 0.01 and settle[1] < 3.0  # metres, degrees after the OSC settle
    assert "| ours-ur5e-arm | 1/1" in done.stdout or "| ours-ur5e-arm | 0/1" in done.stdout
