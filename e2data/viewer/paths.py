"""Entity paths of e2data recordings (one place, shared by the recording, the blueprint and the tests).

Everything spatial lives under ``world`` = the episode's base frame (metres, the source's base/world axes).
A camera entity carries ``T_base_cam`` as its transform and the pinhole; its image and the 2D overlay are
children of it, so they are drawn both in the camera's 2D view and inside its frustum in 3D.
"""

from __future__ import annotations

WORLD = "world"
EE = "world/ee"  # Transform3D T_base_ee + axes
EE_GRIPPER = "world/ee/gripper"  # a point at the EE whose size and colour show the openness
EE_CMD = "world/ee_cmd"  # commanded T_base_ee (when the source has it)
TRAJ_FULL = "world/trajectory/full"  # the whole end-effector path (static)
TRAJ_PAST = "world/trajectory/past"  # the last `trail` steps up to now
TRAJ_FUTURE = "world/trajectory/future"  # the next horizon*stride steps (measured poses)
CAMERAS = "world/cameras"

PLOTS = "plots"
GRIPPER_MEASURED = "plots/gripper/measured"
GRIPPER_COMMANDED = "plots/gripper/commanded"
FAILING = "plots/checks/failing"
CHECKS = "checks"
INFO = "info"

# `e2data view store`
STORE_EPISODE_PATH = "world/episode/ee_path"
STORE_CAMERA_POSITIONS = "world/camera_positions"
STORE_PLOTS = "plots/episodes"


def camera(name: str) -> str:
    return f"{CAMERAS}/{_part(name)}"


def image(name: str) -> str:
    return f"{camera(name)}/image"


def robot_mask(name: str) -> str:
    """The camera's robot mask (a segmentation image over its frame)."""
    return f"{camera(name)}/robot_mask"


def overlay(name: str, what: str) -> str:
    """what: ee, targets, target_path, off_image."""
    return f"{camera(name)}/overlay/{what}"


def targets_plot(name: str, what: str) -> str:
    """what: translation (metres, camera axes), rotation (rot6d), gripper ([-1, 1])."""
    return f"{PLOTS}/targets/{_part(name)}/{what}"


def visible_plot(name: str) -> str:
    return f"{PLOTS}/visible/{_part(name)}"


def check(flag: str) -> str:
    return f"{CHECKS}/{_part(flag)}"


def _part(name: str) -> str:
    """One entity-path part from a free-form name (camera names and check names contain ':' and spaces)."""
    out = "".join(c if (c.isalnum() or c in "-_.") else "_" for c in str(name))
    while "__" in out:
        out = out.replace("__", "_")
    return out.strip("_") or "_"
