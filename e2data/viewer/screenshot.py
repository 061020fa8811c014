"""Open a saved recording in a headless rerun viewer: screenshots (docs) and the views' own error reports (tests).

Needs the viewer binary installed with rerun-sdk and a graphics adapter; without a GPU, Mesa's lavapipe
Vulkan driver works (Debian/Ubuntu: ``apt-get install mesa-vulkan-drivers``). ``vulkan_available()`` says
whether a Vulkan driver is installed at all.
"""

from __future__ import annotations

import glob
import socket
import time
from dataclasses import dataclass

from ..errors import E2DataError


@dataclass
class ViewState:
    view_class: str
    name: str
    origin: str
    reports: list[tuple[str, str]]  # (severity, summary)


def vulkan_available() -> bool:
    """Whether a Vulkan driver (ICD) is installed, or named by the loader's ``VK_ICD_FILENAMES`` /
    ``VK_DRIVER_FILES`` (e.g. Mesa's lavapipe unpacked outside the system folders)."""
    import os

    named = [p for k in ("VK_DRIVER_FILES", "VK_ICD_FILENAMES") for p in os.environ.get(k, "").split(os.pathsep) if p]
    if any(os.path.isfile(p) for p in named):
        return True
    return bool(glob.glob("/usr/share/vulkan/icd.d/*.json") or glob.glob("/etc/vulkan/icd.d/*.json"))


def viewer_executable() -> str | None:
    """The rerun viewer installed with rerun-sdk (next to this Python, or in the rerun_cli package), else PATH."""
    import shutil
    import sys
    from pathlib import Path

    here = Path(sys.executable).parent / "rerun"
    if here.is_file():
        return str(here)
    try:
        import rerun_cli

        packaged = Path(rerun_cli.__file__).parent / "rerun"
        if packaged.is_file():
            return str(packaged)
    except ImportError:
        pass
    return shutil.which("rerun")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_headless(
    rrd_path,
    png_path=None,
    timeline: str = "step",
    time_value: int | None = None,
    settle_s: float = 2.0,
    timeout_s: float = 60.0,
) -> list[ViewState]:
    """Load ``rrd_path`` in a headless viewer, put the cursor at ``time_value`` on ``timeline`` (paused),
    optionally save a screenshot to ``png_path``; return every view with its warnings and errors."""
    from rerun.experimental import ViewerClient

    exe = viewer_executable()
    if exe is None:
        raise E2DataError("the rerun viewer executable is not installed (pip install rerun-sdk)")
    v = ViewerClient.spawn(headless=True, port=_free_port(), executable_path=exe, hide_welcome_screen=True)
    try:
        v.open(str(rrd_path))
        t0 = time.time()
        while True:
            st = v.get_state()
            if not st.loading and st.recordings and st.recordings[0].timelines:
                break
            if time.time() - t0 > timeout_s:
                raise E2DataError(f"{rrd_path}: the viewer did not finish loading in {timeout_s:.0f} s")
            time.sleep(0.2)
        if time_value is not None:
            v.set_time(timeline, sequence=int(time_value), play_state="paused")
        time.sleep(settle_s)  # frames decode and views lay out over a few UI passes
        st = v.get_state()
        views = [
            ViewState(x.view_class, x.name, x.origin, [(r.severity, r.summary) for r in x.reports]) for x in st.views
        ]
        if png_path is not None:
            v.save_screenshot(str(png_path))
        return views
    finally:
        v.quit()
