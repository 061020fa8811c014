"""`e2data view episode N|ID` and `e2data view store`: rerun recordings of stored episodes."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from .common import StoreOpt, console, out, progress_bar, split_list, user_errors
from .selection import EpisodeListOpt, SplitOpt, WhereOpt, selected

app = typer.Typer(
    name="view",
    help="See stored episodes in rerun: cameras as frustums with their images in the base frame, the end-effector "
    "and its decoded targets projected into every camera, plots and checks.\n\n"
    "Example: e2data view episode 1 --store store.zarr --save ep1.rrd",
    no_args_is_help=True,
    context_settings={"help_option_names": ["-h", "--help"]},
)

SaveOpt = Annotated[
    Path | None,
    typer.Option(
        "--save",
        help="Write the recording to this .rrd file instead of opening a viewer (open it later with `rerun FILE`).",
        show_default=False,
        dir_okay=False,
    ),
]
ServeOpt = Annotated[
    bool,
    typer.Option(
        "--serve",
        help="Serve rerun's web viewer on a local port (for machines without a screen) and wait; Ctrl-C stops.",
    ),
]
WebPortOpt = Annotated[
    int, typer.Option("--web-port", min=1, max=65535, help="HTTP port of the web viewer (with --serve).")
]
GrpcPortOpt = Annotated[
    int,
    typer.Option(
        "--grpc-port", min=1, max=65535, help="Port of the rerun data server the web viewer reads from (with --serve)."
    ),
]
BindOpt = Annotated[
    str,
    typer.Option(
        "--bind", help="Address the data server listens on (with --serve); 0.0.0.0 to reach it from other machines."
    ),
]


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="view")


def _new_recording(name: str):
    import uuid

    import rerun as rr

    return rr.RecordingStream("e2data", recording_id=f"{name}-{uuid.uuid4().hex[:8]}")


def _output(rec, blueprint, save: Path | None, serve: bool, web_port: int, grpc_port: int, bind: str) -> str | None:
    """Attach the sinks before anything is logged. Returns the web viewer URL when serving."""
    import rerun as rr

    from ..errors import E2DataError

    if save is not None:
        if save.exists() and save.is_dir():
            raise E2DataError(f"--save {save}: is a directory, expected a .rrd file path")
        if not save.parent.exists():
            raise E2DataError(f"--save {save}: the folder {save.parent} does not exist")
    if serve:
        try:
            server = rr.GrpcServerSink(bind_ip=bind, port=grpc_port)
        except Exception as exc:
            raise E2DataError(
                f"--serve: cannot listen on {bind}:{grpc_port} ({exc}); pick another --grpc-port"
            ) from None
        sinks = [server] + ([rr.FileSink(str(save))] if save is not None else [])
        rec.set_sinks(*sinks, default_blueprint=blueprint)
        try:
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=server.uri)
        except Exception as exc:
            raise E2DataError(
                f"--serve: cannot serve the web viewer on port {web_port} ({exc}); pick another --web-port"
            ) from None
        from urllib.parse import quote

        return f"http://127.0.0.1:{web_port}/?url={quote(server.uri, safe='')}"
    if save is not None:
        rec.save(str(save), default_blueprint=blueprint)
        return None
    import os
    import sys

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise E2DataError(
            "no screen here (DISPLAY is not set) to open the rerun viewer: use --save FILE.rrd or --serve"
        )
    try:
        from ..viewer.screenshot import viewer_executable

        rec.spawn(default_blueprint=blueprint, executable_path=viewer_executable())
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise E2DataError(f"cannot start the rerun viewer ({first}); use --save FILE.rrd or --serve") from None
    return None


def _finish(rec, url: str | None, save: Path | None, what: str, t0: float) -> None:
    rec.flush()
    took = time.perf_counter() - t0
    if save is not None and url is None:
        rec.disconnect()
        out.print(f"wrote {save} ({save.stat().st_size / 1e6:.2f} MB) with {what} in {took:.2f} s", highlight=False)
    if url is not None:
        import signal

        # Ctrl-C stops the serving even when this process was started with SIGINT ignored (a child of a
        # process that ignores it, e.g. a test runner's worker, inherits that, and Python then installs no handler).
        signal.signal(signal.SIGINT, signal.default_int_handler)
        try:  # entered before "ready" is printed: a Ctrl-C right after it still ends the serving cleanly
            out.print(f"{what} ready in {took:.2f} s; open {url}  (Ctrl-C to stop)", highlight=False, soft_wrap=True)
            while True:  # short sleeps: a Ctrl-C that the kernel delivers to one of rerun's threads only sets
                time.sleep(0.25)  # Python's flag, which the main thread sees when it next wakes
        except KeyboardInterrupt:
            console.print("stopped")
        finally:
            rec.disconnect()
            if save is not None:
                out.print(f"wrote {save}", highlight=False)


@app.command(
    "episode",
    epilog="Example: e2data view episode 1 --store store.zarr --save ep1.rrd   |   "
    "e2data view episode 1 --snapshot frame.png --frame 20   |   e2data view episode -1 --serve",
    context_settings={"ignore_unknown_options": True},
)  # so that `episode -1` is an index, not an option
@user_errors
def episode(
    index: Annotated[
        str,
        typer.Argument(
            metavar="EPISODE",
            help="Episode index (its position: indices renumber after a delete; negative counts from the end) "
            "or its 12-digit id, which never changes (`e2data episodes` lists both).",
        ),
    ],
    store: StoreOpt = None,
    save: SaveOpt = None,
    serve: ServeOpt = False,
    cameras: Annotated[
        str | None,
        typer.Option("--cameras", help="Comma-separated cameras to show \\[default: all].", show_default=False),
    ] = None,
    every: Annotated[int, typer.Option("--every", min=1, help="Log every N-th step only (long episodes).")] = 1,
    snapshot: Annotated[
        Path | None,
        typer.Option(
            "--snapshot",
            help="Also draw step --frame of every camera with the projections into this PNG "
            "(alone, it opens no viewer).",
            show_default=False,
            dir_okay=False,
        ),
    ] = None,
    frame: Annotated[int, typer.Option("--frame", help="Step drawn by --snapshot.")] = 0,
    web_port: WebPortOpt = 9090,
    grpc_port: GrpcPortOpt = 9876,
    bind: BindOpt = "127.0.0.1",
):
    """Show one episode in rerun (or save it as .rrd, serve it, or draw one step as a PNG).

    A timeline in steps and one in seconds; in 3D (base frame) every camera as a pinhole with its image, the
    end-effector axes, its past and future path and the gripper opening; per camera the image with the
    end-effector and the next H targets decoded from the stored targets (D_r), with markers for projections off
    the image or behind the camera; plots of the gripper, the targets and the per-step checks; the language,
    source, task, success and calibration provenance as text.
    """
    from ..errors import E2DataError
    from ..store.reader import open_store

    t0 = time.perf_counter()
    s = open_store(store)
    ep = s.episode(index)
    cams = split_list(cameras) or None
    if snapshot is not None:
        from ..viewer.overlay import save_snapshot
        from ..viewer.recording import select_cameras

        if not -len(ep) <= frame < len(ep):
            raise E2DataError(f"episode {ep.index}: --frame {frame}: expected a step in 0..{len(ep) - 1}")
        if snapshot.suffix.lower() != ".png":
            raise E2DataError(f"--snapshot {snapshot}: expected a .png file name")
        save_snapshot(snapshot, ep, frame % len(ep), select_cameras(ep, cams))
        out.print(f"wrote {snapshot} (episode {ep.index}, step {frame % len(ep)})", highlight=False)
        if save is None and not serve:
            return
    from ..viewer.blueprint import episode_blueprint, scene_eye
    from ..viewer.recording import log_episode, select_cameras, select_steps

    names = select_cameras(ep, cams)
    select_steps(len(ep), every)
    rec = _new_recording(f"episode{ep.index}")
    url = _output(rec, episode_blueprint(names, eye=scene_eye(ep, names)), save, serve, web_port, grpc_port, bind)
    with progress_bar() as bar:
        task = bar.add_task(f"episode {ep.index}: {len(ep)} steps", total=1 + len(names))
        log_episode(rec, ep, names, every, progress=lambda n: bar.advance(task, n))
    _finish(
        rec,
        url,
        save,
        f"episode {ep.index} (id {ep.id}, {ep.source}:{ep.source_id}, {len(ep)} steps, {len(names)} cameras)",
        t0,
    )


@app.command(
    "store",
    epilog="Example: e2data view store --store store.zarr --episodes 0:50 --save store.rrd   |   "
    'e2data view store --where "NOT success" --save failures.rrd',
)
@user_errors
def store_cmd(
    store: StoreOpt = None,
    episodes: EpisodeListOpt = None,
    where: WhereOpt = None,
    split: SplitOpt = None,
    save: SaveOpt = None,
    serve: ServeOpt = False,
    checks: Annotated[
        bool, typer.Option("--checks/--no-checks", help="Run the store checks per episode and plot the failures.")
    ] = True,
    web_port: WebPortOpt = 9090,
    grpc_port: GrpcPortOpt = 9876,
    bind: BindOpt = "127.0.0.1",
):
    """Show a summary across the episodes of a store in rerun.

    On an `episode` timeline: each episode's end-effector path, every camera's pose, intrinsics and first frame
    (calibration outliers jump out), all fixed-camera positions at once, and per-episode steps, success and
    failed checks.
    """
    from ..errors import E2DataError
    from ..store.reader import open_store
    from ..viewer.blueprint import store_blueprint
    from ..viewer.recording import log_store

    t0 = time.perf_counter()
    s = open_store(store)
    idx = selected(s, where, episodes, split)
    if not idx:
        raise E2DataError(
            f"the selection (--episodes, --where, --split) selects no episode of the {len(s)} in {s.path}"
        )
    cams = s.index.camera_names()
    rec = _new_recording("store")
    url = _output(rec, store_blueprint(cams), save, serve, web_port, grpc_port, bind)
    with progress_bar() as bar:
        task = bar.add_task("episodes", total=len(idx))
        log_store(rec, s, idx, checks, progress=lambda n: bar.advance(task, n))
    _finish(rec, url, save, f"{len(idx)} episodes of {s.path}", t0)
