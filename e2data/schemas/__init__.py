"""Versioned, language-neutral store schemas (JSON). The writer, the reader, ``validate``, the episode checks,
the episode transforms and the exports all read them.

:func:`array_fields` turns a schema's array entries into :class:`ArrayField` records (no zarr, no numpy: the
in-memory ``Episode`` checks use them too); ``store/arrays.py`` adds the storage side (creating and checking
zarr arrays). The keys of an array entry are described in the schema's own ``array_keys``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

CURRENT = "e2data/v3"
KINDS = ("segment", "camera")  # the arrays of a segment, of a segment's camera


@cache
def load(name: str = CURRENT) -> dict:
    """Return the schema description for ``name`` (e.g. 'e2data/v3')."""
    version = name.split("/")[-1]
    return json.loads(resources.files(__package__).joinpath(f"{version}.json").read_text())


@dataclass(frozen=True)
class ArrayField:
    """One array entry of the schema. ``shape`` and ``chunks`` hold ints and symbolic dim names (``N`` = one row
    per step, ``B`` = bytes, named dims such as ``H``, ``J``, ``Hpx``, ``Wpx``).

    ``attribute`` is the ``Episode`` (kind 'segment') or ``Camera`` (kind 'camera') attribute the array holds,
    None for the arrays the writer computes (targets, frames). ``episode_dtype`` is that attribute's dtype;
    ``scale`` (or None) relates the two: stored = episode value * scale, rounded and saturated to ``dtype``.
    ``image`` (or None) marks a per-camera array shaped like the camera's frames, (N, Hpx, Wpx, ...): it turns
    with the frame and is resized with this interpolation ('nearest', 'linear' or 'area'). ``digest``: folded
    into the episode's content digest. ``check``: the value check of an optional array ('rigid' poses,
    'openness' in [0, 1], 'labels': every value a key of ``labels``). ``labels``: value -> name of a label
    array (robot_mask: 0 scene, 1 arm, 2 gripper), None for other arrays. ``lerobot``: how ``export lerobot``
    writes it (None: not exported)."""

    kind: str
    name: str
    dtype: str
    shape: tuple
    chunks: tuple
    codecs: tuple  # ((codec name, ((configuration key, value), ...)), ...) in chain order
    optional: bool
    fill_value: float | int
    separator: str = "/"  # of the chunk keys ('.': every chunk file in the array's folder, no folder per chunk)
    attribute: str | None = None
    episode_dtype: str = ""
    scale: float | None = None
    image: str | None = None
    digest: bool = False
    check: str | None = None
    units: str = ""
    description: str = ""
    labels: dict[int, str] | None = field(default=None, compare=False)
    lerobot: dict | None = field(default=None, compare=False)

    @property
    def per_step(self) -> bool:
        """One row per step: trimming an episode keeps the rows of the steps it keeps."""
        return self.shape[0] == "N"


IMAGE_RESIZE = ("nearest", "linear", "area")
CHECKS = ("rigid", "openness", "labels")


def _field(kind: str, name: str, s: dict) -> ArrayField:
    codecs = tuple(
        (c, ()) if isinstance(c, str) else (c["name"], tuple(sorted(c.get("configuration", {}).items())))
        for c in s.get("codecs", [])
    )
    image = s.get("image")
    if image is not None and (image.get("resize") not in IMAGE_RESIZE or s["shape"][1:3] != ["Hpx", "Wpx"]):
        raise ValueError(
            f"schema: {kind} array {name!r}: 'image' needs shape (N, Hpx, Wpx, ...) and a resize in {IMAGE_RESIZE}"
        )
    if s.get("check") is not None and s["check"] not in CHECKS:
        raise ValueError(f"schema: {kind} array {name!r}: 'check' must be one of {CHECKS}")
    labels = None if s.get("labels") is None else {int(value): str(n) for value, n in s["labels"].items()}
    if (s.get("check") == "labels") != (labels is not None):
        raise ValueError(f"schema: {kind} array {name!r}: 'labels' and check 'labels' go together")
    return ArrayField(
        kind,
        name,
        s["dtype"],
        tuple(s["shape"]),
        tuple(s["chunks"]),
        codecs,
        bool(s.get("optional", False)),
        float(s["fill_value"]) if s["fill_value"] == "NaN" else s["fill_value"],
        s.get("chunk_key_separator", "/"),
        attribute=None if s.get("computed") else s.get("episode_field", name),
        episode_dtype=s.get("episode_dtype", s["dtype"]),
        scale=None if s.get("scale") is None else float(s["scale"]),
        image=None if image is None else image["resize"],
        digest=bool(s.get("digest", False)),
        check=s.get("check"),
        units=s.get("units", ""),
        description=s.get("description", ""),
        labels=labels,
        lerobot=s.get("lerobot"),
    )


@cache
def array_fields(kind: str, schema: str = CURRENT) -> dict[str, ArrayField]:
    """name -> ArrayField of the arrays of ``kind`` ('segment' or 'camera'), in the schema's order."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}")
    return {name: _field(kind, name, s) for name, s in load(schema)[kind]["arrays"].items()}


def optional_fields(kind: str) -> list[ArrayField]:
    """The optional arrays an ``Episode`` ('segment') or ``Camera`` ('camera') may carry, in the schema's order:
    the generic per-step arrays (None on the episode = not recorded, no array in the segment). Every other
    array has its own code (it is required, or computed by the writer)."""
    return [f for f in array_fields(kind).values() if f.optional and f.attribute is not None]
