"""The episode-selection options every command that selects episodes shares: --where, --episodes, --split.

Use them as parameters (``where: WhereOpt = None``) and resolve with ``selected(store, where, episodes, split)``
(``e2data.curation.select.select_episodes``), so one vocabulary serves every command.
"""

from __future__ import annotations

from typing import Annotated

import typer

WhereOpt = Annotated[
    str | None,
    typer.Option(
        "--where",
        help="SQL condition over the episode table (see `e2data episodes --help`), "
        "e.g. \"success AND length >= 40 AND task LIKE 'pick%'\".",
        show_default=False,
    ),
]
EPISODES_HELP = (
    "Episodes by index, 12-digit id or index range, e.g. 3,6198378d6cf6,10:20. An index is a position: "
    "indices renumber after a delete; ids never change (`e2data episodes` lists both)."
)
EpisodeListOpt = Annotated[str | None, typer.Option("--episodes", help=EPISODES_HELP, show_default=False)]
SplitOpt = Annotated[
    str | None,
    typer.Option(
        "--split",
        help="Only this part of the store's split: train, val or test (see `e2data split`).",
        show_default=False,
    ),
]

TABLE_HELP = (
    "Columns of `episodes`: index (the position; renumbers after a delete), key, run, uid, source, source_id, "
    "id (the stable 12-digit id), task, robot, language (list), instruction, success, length, duration, fps, "
    "cameras (list), calibrated, calibration (per camera: calibration.<camera>.calibrated / version / "
    "residual_rot_deg / residual_trans_mm / reproj_px / quality), "
    "split, deleted, segment, store, metadata (JSON), meta_<field> for every metadata field, and "
    "ee_visible_fraction / ee_in_front_fraction (over the fixed, calibrated cameras, the smallest fraction of steps "
    "the end-effector projects inside the image / in front: validate --min-visible's check). "
    "Other tables: cameras (one row per episode camera), geometry (index, camera, ee_in_front, ee_visible: "
    "fraction of steps the end-effector projects in front of / inside the image)."
)


def selected(store, where: str | None = None, episodes: str | None = None, split: str | None = None) -> list[int]:
    """Indices of the episodes of an opened store that pass --where, --episodes and --split."""
    from ..curation.select import select_episodes

    return select_episodes(store, where=where, episodes=episodes, split=split)
