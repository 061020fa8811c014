"""An e2data store as a source: copy a filtered subset into another store (curation, re-targeting).

JPEG frames are copied as stored bytes (no re-encoding when the output encoding is JPEG), and video frames as
their stored packets and GOP positions (``episode.VideoPackets``), which the writer stores as they are when it
writes their codec, crf and gop (``StoreWriter.copies``; else it decodes and encodes them). PNG frames are
decoded and encoded in the output's encoding. ``reencode`` hands video frames on decoded instead, so they are
always encoded again. A transform that changes a camera's pixels (``resize`` to another size, ``upright``
turning it) decodes its frames; ``trim_idle`` keeps the packets of whole GOPs and decodes a camera's frames
where it cuts a GOP (the summary names those episodes). Poses, K, calibration provenance and every optional
array of the schema (``schemas.optional_fields``: gripper_cmd, ee_pose_cmd, joints, depth, any other) are
copied as the reader returns them; targets are recomputed by the writer, so a copy can change the horizon or
stride.

Identity: each copy names the stored episode it copies and what it changes (``episode.Parent``). A copy that
changes nothing (no transform, every camera, the parent's horizon, stride and encoding, and for video frames
the packets copied, not re-encoded) keeps the parent's identity and id, so a store and its curated subsets or
byte copies hold the same episode once (``merge`` deduplicates them); a transformed or re-encoded copy gets a
new identity that records the parent's id (``metadata["parent"]``; ``store.writer.copy_identity``).
"""

from __future__ import annotations

from ..episode import Camera, Episode, Parent, VideoPackets
from ..errors import E2DataError
from ..schemas import optional_fields
from .base import Converter, Item


def _with_optional(target, view, kind: str):
    """``target`` (an Episode or Camera) with every optional array of the schema that ``view`` (the stored
    episode or camera) records, as the reader returns it (``schemas.optional_fields``)."""
    for f in optional_fields(kind):
        value = getattr(view, f.attribute)
        if value is not None:
            setattr(target, f.attribute, value)
    return target


class StoreConverter(Converter):
    """Options: input (store path), sources, tasks, robots (lists; empty = all), min_steps, cameras (subset),
    calibrated_only (drop episodes with an uncalibrated camera among those kept), select (indices like
    3,7,10:20: what the command resolved --where/--split/--episodes to; ``where``/``split`` are kept as the
    selection's text), trim_idle, resize (px) and upright (converters/transforms.py, in that order), reencode
    (video frames decoded, never handed on as packets; in the run key only when set)."""

    name = "store"

    def __init__(
        self,
        input: str,
        sources=(),
        tasks=(),
        robots=(),
        min_steps: int = 1,
        cameras=(),
        calibrated_only: bool = False,
        where: str | None = None,
        split: str | None = None,
        episodes: str | None = None,
        select: str | None = None,
        trim_idle: bool = False,
        resize: int | None = None,
        upright: bool = False,
        reencode: bool = False,
        **kw,
    ):
        from ..selection import parse_indices
        from ..store.reader import Store

        super().__init__(
            input=str(input),
            sources=sorted(sources),
            tasks=sorted(tasks),
            robots=sorted(robots),
            min_steps=int(min_steps),
            cameras=list(cameras),
            calibrated_only=bool(calibrated_only),
            where=where or None,
            split=split or None,
            episodes=episodes or None,
            select=select or None,
            trim_idle=bool(trim_idle),
            resize=None if resize is None else int(resize),
            upright=bool(upright),
            **({"reencode": True} if reencode else {}),  # the run keys of copies without it stay
        )
        self.store = Store(str(input))
        chosen = None if select is None else set(parse_indices(select, len(self.store)) or ())
        self._items = [
            Item(key=f"{e.run}/{e.key}", ordinal=e.index, payload=e.index)
            for e in self.store.index
            if (chosen is None or e.index in chosen) and self._keep(e)
        ]
        if not self._items:
            raise E2DataError(f"no episode of {self.options['input']} matches the filters")
        self._copied: list[str] = []  # ids of the stored episodes converted by this run (summary)
        self._cut: list[str] = []  # ids of those whose video frames were decoded: --trim-idle cut a GOP

    def run_options(self) -> dict:
        """``select`` (the indices that --where/--split/--episodes resolved to) is not part of the run key:
        the selection's text is, so a rerun after the input grew resumes instead of copying again."""
        return {k: v for k, v in super().run_options().items() if k != "select"}

    def input_description(self) -> str:
        return f"store:{self.options['input']}"

    def _keep(self, e) -> bool:
        o = self.options
        if o["sources"] and e.source not in o["sources"]:
            return False
        if o["tasks"] and e.task not in o["tasks"]:
            return False
        if o["robots"] and e.robot not in o["robots"]:
            return False
        if e.steps < o["min_steps"]:
            return False
        cams = o["cameras"] or list(e.cameras)
        if any(c not in e.cameras for c in cams):
            return False
        if o["calibrated_only"] and not all(e.cameras[c].calibrated for c in cams):
            return False
        return True

    def items(self) -> list[Item]:
        return list(self._items)

    def convert(self, item: Item) -> Episode:
        ep = self.store.episode(item.payload)
        names = self.options["cameras"] or list(ep.cameras)
        cams = {}
        for n in names:
            c = ep.cameras[n]
            if c.encoding == "jpeg":
                kw = dict(jpeg=[c.encoded(t) for t in range(len(c))])
            elif c.video and not self.options.get("reencode"):
                packets, positions = c.packets()
                kw = dict(packets=VideoPackets(c.encoding, c.crf, c.gop, tuple(packets), positions))
            else:
                kw = dict(rgb=c.rgb)
            cams[n] = _with_optional(
                Camera(
                    K=c.K,
                    T_base_cam=c.pose,
                    width=c.width,
                    height=c.height,
                    wrist=c.wrist,
                    calibrated=c.calibrated,
                    calibration=dict(c.calibration),
                    **kw,
                ),
                c,
                "camera",
            )
        meta = dict(ep.metadata)
        meta["copied_from"] = {
            "store": self.options["input"],
            "episode": item.payload,
            "id": ep.id,
            "run": ep.entry.run,
        }
        out = Episode(
            source=ep.source,
            source_id=ep.source_id,
            ee_pose=ep.ee_pose,
            gripper=ep.gripper,
            timestamps=ep.timestamps,
            cameras=cams,
            language=ep.language,
            task=ep.task,
            robot=ep.robot,
            success=ep.success,
            metadata=meta,
        )
        out = self._transform(_with_optional(out, ep, "segment"))
        out.parent = Parent(
            identity=ep.entry.identity,
            horizon=ep.entry.segment.horizon,
            stride=int(ep.entry.segment.targets.get("stride", 1)),
            encoding=ep.entry.segment.cameras[next(iter(ep.entry.cameras))].encoding if ep.entry.cameras else "",
            changes=self._changes(list(ep.cameras), names),
        )
        self._copied.append(ep.id)
        if out.metadata.get("trim_idle", {}).get("gops_cut"):
            self._cut.append(ep.id)
        return out

    def _changes(self, stored: list[str], kept: list[str]) -> dict:
        """The content changes of a copy (``Parent.changes``): the transforms asked for and a camera subset."""
        o = self.options
        changes = {k: o[k] for k in ("trim_idle", "upright", "resize") if o[k]}
        if set(kept) != set(stored):
            changes["cameras"] = sorted(kept)
        return changes

    def summary(self) -> str:
        """The ids of the stored episodes this run copied (a copy that changes nothing keeps its id)."""
        from ..selection import format_ids

        if not self._copied:
            return ""
        ids = format_ids(self._copied, rest="e2data episodes lists every id")
        note = f"copied {len(self._copied)} episodes of {self.options['input']}: {ids}"
        if self._cut:
            cut = format_ids(self._cut, rest="e2data episodes lists every id")
            note += f"; {len(self._cut)} had a GOP cut by --trim-idle, so their video frames were decoded: {cut}"
        return note

    def _transform(self, ep: Episode) -> Episode:
        """The transforms (converters/transforms.py) the options ask for: trim idle, upright, resize."""
        o = self.options
        if not (o["trim_idle"] or o["upright"] or o["resize"]):
            return ep
        from . import transforms

        if o["trim_idle"]:
            ep = transforms.trim_idle(ep)
        if o["upright"]:
            ep = transforms.upright(ep)
        if o["resize"]:
            ep = transforms.resize(ep, o["resize"])
        return ep
