"""`e2data curate`: filtered copies keep frames byte for byte and recompute targets."""

import numpy as np
from synthetic import synthetic_episode
from typer.testing import CliRunner

import e2data
from e2data.cli import app
from e2data.store import RunInfo, StoreWriter
from e2data.validate import validate_episode

runner = CliRunner()


def test_curate_filters_and_retargets(tmp_path):
    src = tmp_path / "src.zarr"
    w = StoreWriter(str(src), RunInfo(source="synthetic", input="t"))
    for i in range(4):
        ep = synthetic_episode(T=6 + 4 * i, seed=i)
        ep.task = "long" if i % 2 else "short"
        ep.success = i != 3
        w.write(ep, key=str(i), ordinal=i)
    out = tmp_path / "out.zarr"
    res = runner.invoke(
        app,
        [
            "curate",
            "--store",
            str(src),
            "--out",
            str(out),
            "--tasks",
            "long",
            "--success-only",
            "--cameras",
            "front",
            "--horizon",
            "8",
            "--stride",
            "2",
        ],
    )
    assert res.exit_code == 0, res.output
    a, b = e2data.open_store(src), e2data.open_store(out)
    assert len(b) == 1  # episodes 1 (long, success) kept; 3 is long but failed
    e_src, e_out = a.episode(1), b.episode(0)
    assert list(e_out.cameras) == ["front"] and e_out.source_id == e_src.source_id
    assert [e_out.cameras["front"].encoded(t) for t in range(len(e_out))] == [
        e_src.cameras["front"].encoded(t) for t in range(len(e_src))
    ]
    np.testing.assert_allclose(e_out.ee_pose, e_src.ee_pose)
    assert e_out.targets["front"].shape == (len(e_out), 8, 10) and e_out.target_spec["stride"] == 2
    assert validate_episode(e_out) == []
    assert e_out.metadata["copied_from"]["episode"] == 1
    res = runner.invoke(app, ["curate", "--store", str(src), "--out", str(tmp_path / "none.zarr"), "--tasks", "nope"])
    assert res.exit_code == 1 and "no episode" in res.output
    assert not (tmp_path / "none.zarr").exists()
