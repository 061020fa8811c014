"""Robot masks: per-pixel labels of the robot in a simulator's camera image, rendered by MuJoCo.

Labels (uint8, one per pixel): ``SCENE`` 0 everything else, ``ARM`` 1 the arm's links, its mount, base and
pedestal, ``GRIPPER`` 2 the gripper (hand body, fingers, pads). A mask has the frame's size and orientation:
pixel (row, col) of the mask labels pixel (row, col) of the frame rendered at the same instant.

Which element is the robot is decided by MuJoCo bodies (``RobotBodies``): a body takes the label of the
nearest of itself and its ancestors that a rule names (an exact body name or a name prefix), else 0. A geom
or site takes its body's label, so everything attached below a robot body is robot; the gripper, a subtree of
the arm, takes its own label because its bodies are nearer. Facts:

* robosuite 1.4 (and LIBERO, whose scenes are robosuite 1.4 models) names robot ``i``'s arm bodies
  ``robot{i}_*`` (``robot0_base`` ... ``robot0_right_hand``), its mount ``mount{i}_*`` (``mount0_base``,
  ``mount0_pedestal``, ...) and its gripper ``gripper{i}_*`` (``gripper0_right_gripper``, the fingers); the
  naming prefixes come from ``RobotModel``/``GripperModel``/``MountModel`` (``models/robots``, ``models/grippers``,
  ``models/mounts``).
* Meta-world 3.x's Sawyer (``assets/objects/assets/xyz_base.xml``, included by every task) is the subtree of
  body ``base`` (pedestal, torso, head, ``right_arm_base_link`` ... ``right_hand``); its gripper is the subtree
  of body ``hand`` (``rightclaw``/``rightpad``, ``leftclaw``/``leftpad``). No other body has these names.

Rendering: MuJoCo's segmentation pass (``mjRND_SEGMENT`` + ``mjRND_IDCOLOR``) draws every element of a
scene (``MjvScene``, filled by ``mjv_updateScene`` with the frame's camera and options) opaque in the colour
``segid + 1`` (0 = background); the scene's geom with that ``segid`` says which model element (``objtype``,
``objid``) it is. Elements hidden by their group or by alpha 0 are not in the scene. Elements with a negative
alpha (robosuite hides its sites so: ``set_sites_visibility`` negates their alpha) are in the scene and drawn
invisibly by the colour pass, but opaque by the segmentation pass: ``drop_invisible`` takes every element of
alpha <= 0 out of the scene first, so the mask labels the pixels the frame shows. A translucent element
(0 < alpha < 1) labels its pixels. Geoms and sites are labelled; every other element type (skins, flexes,
tendons, decorations) is 0.

Cost: one lookup per model (``label_lookup``, O(nbody + ngeom + nsite)); per render one extra scene update
and segmentation draw per camera, a pass over the scene's geoms and one gather over the pixels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..errors import E2DataError

SCENE, ARM, GRIPPER = 0, 1, 2
LABELS = {SCENE: "scene", ARM: "arm", GRIPPER: "gripper"}


@dataclass(frozen=True)
class RobotBodies:
    """Rules that name a simulator's robot bodies: ``names`` (exact body name, label) and ``prefixes``
    (body-name prefix, label). An exact name wins over a prefix on the same body."""

    names: tuple[tuple[str, int], ...] = ()
    prefixes: tuple[tuple[str, int], ...] = ()

    def label(self, body: str) -> int | None:
        """The label a rule gives the body itself, None when no rule names it."""
        for name, label in self.names:
            if body == name:
                return label
        for prefix, label in self.prefixes:
            if body.startswith(prefix):
                return label
        return None


def robosuite_bodies(robots: int = 1) -> RobotBodies:
    """robosuite 1.4 / LIBERO: robots ``0 .. robots-1`` by their arm, mount and gripper name prefixes."""
    rules = []
    for i in range(int(robots)):
        rules += [(f"gripper{i}_", GRIPPER), (f"robot{i}_", ARM), (f"mount{i}_", ARM)]
    return RobotBodies(prefixes=tuple(rules))


METAWORLD_BODIES = RobotBodies(names=(("base", ARM), ("hand", GRIPPER)))


@dataclass(frozen=True)
class LabelLookup:
    """Label per model element: ``geom`` (ngeom,) and ``site`` (nsite,) uint8, ``body`` (nbody,) uint8."""

    body: np.ndarray
    geom: np.ndarray
    site: np.ndarray

    def of(self, objtype: int, objid: int) -> int:
        """The label of one rendered element (a ``MjvGeom``'s ``objtype``/``objid``); 0 for other types."""
        import mujoco

        if objid < 0:
            return SCENE
        if objtype == mujoco.mjtObj.mjOBJ_GEOM:
            return int(self.geom[objid])
        if objtype == mujoco.mjtObj.mjOBJ_SITE:
            return int(self.site[objid])
        return SCENE


def label_lookup(model, bodies: RobotBodies) -> LabelLookup:
    """The labels of ``model``'s bodies, geoms and sites (a ``mujoco.MjModel``, or robosuite's wrapper of
    one). MuJoCo orders bodies so that a parent precedes its children: one pass propagates labels down."""
    import mujoco

    model = getattr(model, "_model", model)
    body = np.zeros(model.nbody, dtype=np.uint8)
    for b in range(1, model.nbody):  # body 0 is the world: scene
        own = bodies.label(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or "")
        body[b] = body[model.body_parentid[b]] if own is None else own
    return LabelLookup(
        body=body,
        geom=body[np.asarray(model.geom_bodyid, dtype=np.int64)],
        site=body[np.asarray(model.site_bodyid, dtype=np.int64)],
    )


@functools.cache
def _geom_fields() -> tuple[str, ...]:
    """The fields of ``mujoco.MjvGeom`` (what moving a scene geom copies)."""
    import mujoco

    return tuple(n for n in dir(mujoco.MjvGeom) if not n.startswith("_"))


def drop_invisible(scene) -> None:
    """Take the geoms of alpha <= 0 (``rgba[3]``, the colour the colour pass draws) out of ``scene`` (an
    ``MjvScene`` after ``mjv_updateScene``), in place: the others move down in order and are renumbered
    (``segid`` = their new index, -1 stays -1), ``ngeom`` shrinks. The next ``mjv_updateScene`` rebuilds
    the scene in full."""
    fields = _geom_fields()
    kept = 0
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.rgba[3] <= 0:
            continue
        if kept != i:
            d = scene.geoms[kept]
            for name in fields:
                value = getattr(g, name)
                if isinstance(value, np.ndarray):
                    getattr(d, name)[...] = value
                else:
                    setattr(d, name, value)
        d = scene.geoms[kept]
        if d.segid >= 0:
            d.segid = kept
        kept += 1
    scene.ngeom = kept


def segment_table(scene, lookup: LabelLookup) -> np.ndarray:
    """(scene.ngeom + 1,) uint8: the label of each segmentation colour ``segid + 1`` of ``scene`` after
    ``drop_invisible``; entry 0 is the background."""
    table = np.zeros(scene.ngeom + 1, dtype=np.uint8)
    for i in range(scene.ngeom):
        g = scene.geoms[i]
        if g.segid >= 0:
            table[g.segid + 1] = lookup.of(int(g.objtype), int(g.objid))
    return table


def decode_segment(rgb: np.ndarray, table: np.ndarray) -> np.ndarray:
    """(H,W) uint8 labels of a segmentation render ``rgb`` (H,W,3) uint8 (colour = r + 256 g + 65536 b), in
    the row order of ``rgb``. A colour beyond the table is no segmentation pass of that scene (E2DataError)."""
    ids = rgb[..., 0].astype(np.int64) | (rgb[..., 1].astype(np.int64) << 8) | (rgb[..., 2].astype(np.int64) << 16)
    if ids.max(initial=0) >= len(table):
        raise E2DataError(
            f"robot mask: the segmentation render holds colour {int(ids.max())}, its scene has {len(table) - 1} "
            "elements (the GL context that drew it is not the simulator's own)"
        )
    return table[ids]


def render_segment(scene, context, width: int, height: int, lookup: LabelLookup) -> np.ndarray:
    """(height, width) uint8 labels of ``scene`` (after ``mjv_updateScene``) drawn by ``context`` (an
    ``MjrContext`` whose GL context is current, offscreen buffer at least that large), rows in OpenGL's
    order (bottom row first, like the colour pass read with ``mjr_readPixels``). Drops the invisible
    elements from ``scene`` and leaves its render flags as they were."""
    import mujoco

    drop_invisible(scene)
    flags = scene.flags.copy()
    scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
    scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
    rect = mujoco.MjrRect(0, 0, int(width), int(height))
    try:
        mujoco.mjr_render(rect, scene, context)
        rgb = np.empty((int(height), int(width), 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb=rgb, depth=None, viewport=rect, con=context)
    finally:
        np.copyto(scene.flags, flags)
    return decode_segment(rgb, segment_table(scene, lookup))


def labels_of(seg: np.ndarray, lookup: LabelLookup) -> np.ndarray:
    """(H,W) uint8 labels of ``mujoco.Renderer``'s segmentation output (H,W,2) int32 [objid, objtype]
    (background -1, -1), in its row order."""
    import mujoco

    objid, objtype = seg[..., 0], seg[..., 1]
    out = np.zeros(objid.shape, dtype=np.uint8)
    for kind, table in ((mujoco.mjtObj.mjOBJ_GEOM, lookup.geom), (mujoco.mjtObj.mjOBJ_SITE, lookup.site)):
        hit = (objtype == int(kind)) & (objid >= 0)
        out[hit] = table[objid[hit]]
    return out


class MaskRenderer:
    """Robot masks of a ``mujoco.MjModel`` at ``height`` x ``width`` px through its own segmentation
    ``mujoco.Renderer`` (one GL context, made current at each render, so it can live beside the RGB
    renderer of the same model). ``render`` returns rows top-first, like ``mujoco.Renderer``'s RGB."""

    def __init__(self, model, bodies: RobotBodies, height: int, width: int):
        import mujoco

        self.lookup = label_lookup(model, bodies)
        self.renderer = mujoco.Renderer(model, height=int(height), width=int(width))
        self.renderer.enable_segmentation_rendering()

    def render(self, data, camera, scene_option=None) -> np.ndarray:
        """(H,W) uint8 labels of ``camera`` (id or name) at ``data``'s current poses (``mjv_updateScene``
        reads ``xpos``/``cam_xpos``: call it after the same forward pass as the RGB render); ``scene_option``
        as given to the RGB renderer's ``update_scene`` (None: MuJoCo's defaults)."""
        if scene_option is None:
            self.renderer.update_scene(data, camera=camera)
        else:
            self.renderer.update_scene(data, camera=camera, scene_option=scene_option)
        drop_invisible(self.renderer.scene)
        return labels_of(self.renderer.render(), self.lookup)

    def close(self) -> None:
        """Free the renderer. ``mujoco.Renderer.close`` destroys its GL context, then frees the GL objects of
        its ``MjrContext`` in whichever context is current: its own is made current first (then none is), so
        no other renderer's objects are deleted."""
        gl = getattr(self.renderer, "_gl_context", None)
        if gl is not None:
            gl.make_current()
        self.renderer.close()
