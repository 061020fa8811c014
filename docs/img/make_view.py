"""Regenerate the screenshots of docs/view.md from a small Meta-world store made here.

* ``view_snapshot.png``: ``e2data view episode 0 --snapshot ... --frame FRAME`` (OpenCV, no viewer).
* ``view.png``: the recording of ``e2data view episode 0 --save ...`` opened in the headless rerun viewer at
  step FRAME (``e2data.viewer.screenshot.open_headless``). It needs a Vulkan driver: Mesa's lavapipe
  (``apt-get install mesa-vulkan-drivers``), or its ICD file named in ``VK_ICD_FILENAMES``. Without one only
  the snapshot is made (said on stderr).

The store is ``STORE`` (pick-place-v3, its first seeded demonstration, cameras corner, corner2, gripperPOV),
converted with this checkout's ``e2data``, so the images show what the code stores now (the Meta-world
corner cameras upright, for one). ``tests/test_messages.py`` checks that the committed images agree with the
stored frames' orientation.

    MUJOCO_GL=egl python docs/img/make_view.py            # or: make view-images
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
FRAME = 18  # the step shown: the gripper above the puck, the targets reaching down to it
CAMERAS = ("corner", "corner2", "gripperPOV")
STORE = [
    "convert",
    "metaworld",
    "--tasks",
    "pick-place-v3",
    "--episodes",
    "1",
    "--cameras",
    ",".join(CAMERAS),
    "--size",
    "224",
    "--max-steps",
    "120",
]


def e2data(*args) -> None:
    """Run this checkout's ``e2data`` command line; stop on failure."""
    cmd = [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv.pop(1)); from e2data.cli import main; main()"]
    subprocess.run([*cmd, str(ROOT), *map(str, args)], check=True)


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from e2data.viewer.screenshot import open_headless, vulkan_available

    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "store.zarr"
        e2data(*STORE, "--out", store)
        e2data("view", "episode", 0, "--store", store, "--snapshot", HERE / "view_snapshot.png", "--frame", FRAME)
        if not vulkan_available():
            print("no Vulkan driver: view.png not made (see this script's docstring)", file=sys.stderr)
            return
        rrd = Path(tmp) / "episode.rrd"
        e2data("view", "episode", 0, "--store", store, "--save", rrd)
        views = open_headless(rrd, HERE / "view.png", time_value=FRAME, settle_s=4.0)
        errors = [(v.name, r) for v in views for r in v.reports]
        if errors:
            raise SystemExit(f"the viewer reported: {errors}")


if __name__ == "__main__":
    main()
