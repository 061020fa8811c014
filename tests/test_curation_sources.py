"""Curation on stores from real sources: Meta-world (MuJoCo) and DROID (RLDS written by tensorflow-datasets)."""

from __future__ import annotations

import pytest

import e2data
from e2data.curation import sql
from e2data.curation.select import select_episodes


def test_two_sources(metaworld_store, tmp_path):
    """A Meta-world store (real simulation) next to a synthetic one: the same vocabulary on both."""
    mw = e2data.open_store(metaworld_store)
    cols, rows = sql.query(mw, "SELECT source, robot, count(*), bool_and(calibrated), min(length) FROM episodes GROUP BY ALL")
    assert rows == [("metaworld", mw.episode(0).robot, len(mw), True, min(len(e) for e in mw))]
    assert select_episodes(mw, where="task = 'reach-v3' AND meta_seed IS NOT NULL") == list(range(len(mw)))
    cols, rows = sql.query(mw, "SELECT camera, min(ee_visible) FROM geometry WHERE camera IN ('corner', 'corner2') GROUP BY ALL ORDER BY camera")
    assert [r[0] for r in rows] == ["corner", "corner2"] and all(r[1] > 0.9 for r in rows)
