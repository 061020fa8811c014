"""The store's optional per-step arrays as LeRobot features, from the schema alone.

An optional array (``schemas.optional_fields``) is exported where its schema entry has a ``lerobot`` object
and every exported episode records it with the same per-step shape (a camera's array: every exported episode
that has the camera). Its feature:

* key: the entry's ``feature`` (``{name}`` and ``{camera}`` filled in), by default ``observation.<name>`` and
  ``observation.cameras.<camera>.<name>`` for a camera's array;
* dtype: what the reader returns (the stored dtype, or ``episode_dtype`` for a scaled array);
* shape: the per-step shape flattened row-major (``[1]`` for one value per step), except arrays the schema
  marks ``image``, which keep (height, width[, channels]);
* names: the entry's list, or its format string over the indices of the per-step shape (``'joint_{0}'``,
  ``'m{0}{1}'``), by default ``<name>`` or ``<name>_<i>_<j>``;
* description: the entry's, by default the array's description and units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..schemas import ArrayField, optional_fields


@dataclass(frozen=True)
class Extra:
    """One exported optional array: the schema's ``field`` of ``camera`` (None: a segment array), stored with
    the per-step shape ``tail``."""

    field: ArrayField
    camera: str | None
    tail: tuple[int, ...]

    @property
    def key(self) -> str:
        default = "observation.{name}" if self.camera is None else "observation.cameras.{camera}.{name}"
        return self.field.lerobot.get("feature", default).format(name=self.field.name, camera=self.camera)

    @property
    def shape(self) -> list[int]:
        return list(self.tail) if self.field.image else [int(np.prod(self.tail, dtype=np.int64))]

    def names(self) -> list[str]:
        names, name = self.field.lerobot.get("names"), self.field.name
        if self.field.image:
            return ["height", "width", "channels"][: len(self.tail)]
        if isinstance(names, list):
            return list(names)
        index = list(np.ndindex(self.tail))
        if names is None:
            return [name] if not self.tail else [f"{name}_" + "_".join(map(str, i)) for i in index]
        return [names.format(*i) for i in index]

    def feature(self) -> dict:
        f = self.field
        text = f.lerobot.get("description") or (f.description or f.name) + (f" ({f.units})" if f.units else "")
        return {
            "dtype": f.dtype if f.scale is None else f.episode_dtype,
            "shape": self.shape,
            "names": self.names(),
            "description": text if self.camera is None else f"camera {self.camera}: {text}",
        }

    def rows(self, ep, rows: np.ndarray) -> np.ndarray:
        """The exported ``rows`` of store episode ``ep`` (an EpisodeView), one feature value per row."""
        view = ep if self.camera is None else ep.cameras[self.camera]
        values = getattr(view, self.field.attribute)[rows]
        return values if self.field.image else values.reshape(len(rows), -1)


def extras(eps: list, cameras: list[str]) -> list[Extra]:
    """The optional arrays exported for the store episodes ``eps`` (EpisodeViews) and exported ``cameras``:
    the segment arrays first, then per camera, each in the schema's order (metadata only, no rows read)."""
    out = []
    for f in optional_fields("segment"):
        tails = {ep.recorded(f.name) for ep in eps}
        if f.lerobot is not None and len(tails) == 1 and None not in tails:
            out.append(Extra(f, None, tails.pop()))
    for c in cameras:
        for f in optional_fields("camera"):
            tails = {ep.recorded(f"cameras/{c}/{f.name}") for ep in eps if c in ep.cameras}
            if f.lerobot is not None and len(tails) == 1 and None not in tails:
                out.append(Extra(f, c, tails.pop()))
    return out
