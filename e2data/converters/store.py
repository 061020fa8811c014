"""An e2data store as a source: copy a filtered subset into another store (curation, re-targeting).

Frames are copied as stored bytes (no re-encoding when the output encoding matches); poses, K and
calibration provenance are copied as they are; targets are recomputed by the writer, so a copy can change
the horizon or stride.
"""

from __future__ import annotations

from ..episode import Camera, Episode
from ..errors import E2DataError
from .base import Converter, Item


class StoreConverter(Converter):
    """Options: input (store path), sources, tasks, robots (lists; empty = all), min_steps, cameras (subset),
    calibrated_only (drop episodes with an uncalibrated camera among those kept)."""

    name = "store"

    def __init__(self, input: str, sources=(), tasks=(), robots=(), min_steps: int = 1, cameras=(),
                 calibrated_only: bool = False, **kw):
        from ..store.reader import Store

        super().__init__(input=str(input), sources=sorted(sources), tasks=sorted(tasks), robots=sorted(robots),
                         min_steps=int(min_steps), cameras=list(cameras), calibrated_only=bool(calibrated_only))
        self.store = Store(str(input))
        self._items = [Item(key=f"{e.run}/{e.key}", ordinal=e.index, payload=e.index)
                       for e in self.store.index if self._keep(e)]
        if not self._items:
            raise E2DataError(f"no episode of {self.options['input']} matches the filters")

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
            frames = [c.encoded(t) for t in range(len(c))]
            kw = dict(jpeg=frames) if c.encoding == "jpeg" else dict(rgb=c.rgb)
            cams[n] = Camera(K=c.K, T_base_cam=c.pose, width=c.width, height=c.height, wrist=c.wrist,
                             calibrated=c.calibrated, calibration=dict(c.calibration), depth=c.depth, **kw)
        meta = dict(ep.metadata)
        meta["copied_from"] = {"store": self.options["input"], "episode": item.payload, "run": ep.entry.run}
        return Episode(source=ep.source, source_id=ep.source_id, ee_pose=ep.ee_pose, gripper=ep.gripper,
                       timestamps=ep.timestamps, cameras=cams, language=ep.language, task=ep.task, robot=ep.robot,
                       success=ep.success, gripper_cmd=ep.gripper_cmd, ee_pose_cmd=ep.ee_pose_cmd, joints=ep.joints,
                       metadata=meta)
