"""`e2data export <format>`: write a store out in another dataset format."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from .common import StoreOpt, json_option, out, progress_callback, split_list, tagged, user_errors
from .selection import EpisodeListOpt, SplitOpt, WhereOpt

app = typer.Typer(
    help="Export a store as another dataset format (one sub-command per format).",
    no_args_is_help=True,
    rich_markup_mode="rich",
)


def register(root: typer.Typer) -> None:
    root.add_typer(app, name="export")


@app.command(
    "lerobot",
    epilog="Example: e2data export lerobot --store store.zarr --out lerobot/my_set --split train "
    '--where "success" --video av1 --fps 20',
)
@user_errors
def lerobot(
    out_dir: Annotated[
        str,
        typer.Option(
            "--out", "-o", help="Folder of the LeRobot v3.0 dataset to create (LeRobotDataset(repo_id, root=OUT))."
        ),
    ],
    store: StoreOpt = None,
    where: WhereOpt = None,
    episodes: EpisodeListOpt = None,
    split: SplitOpt = None,
    video: Annotated[
        str,
        typer.Option(
            "--video",
            help="av1 (LeRobot's default), h264, or none (image features with the store's own JPEG/PNG bytes).",
        ),
    ] = "av1",
    fps: Annotated[
        int | None,
        typer.Option(
            "--fps",
            min=1,
            help="Frames per second; a whole fraction of the store's rate keeps every n-th step "
            "\\[default: the store's rate].",
            show_default=False,
        ),
    ] = None,
    action_space: Annotated[
        str,
        typer.Option(
            "--action-space",
            help="ours (camera-relative, as `train`), full, ee, be (absolute pose in the base) or ce "
            "(e2data.action_spaces.ACTION_SPACES).",
        ),
    ] = "ours",
    action_horizon: Annotated[
        int,
        typer.Option("--action-horizon", min=1, help="Future steps in `action` (1 = the next step; N = a chunk of N)."),
    ] = 1,
    action_camera: Annotated[
        str | None,
        typer.Option(
            "--action-camera",
            help="Camera of the camera-relative action spaces \\[default: the first].",
            show_default=False,
        ),
    ] = None,
    targets: Annotated[bool, typer.Option("--targets", help="Add targets.<camera> (H x 10) features.")] = False,
    cameras: Annotated[
        str | None,
        typer.Option("--cameras", help="Export only these cameras (comma-separated).", show_default=False),
    ] = None,
    crf: Annotated[
        int | None,
        typer.Option(
            "--crf",
            min=0,
            max=63,
            help="Video quality (lower = better) \\[default: 30 for av1, 18 for h264].",
            show_default=False,
        ),
    ] = None,
    reencode: Annotated[
        bool,
        typer.Option(
            "--reencode",
            help="Decode and encode a video store's frames even where its GOPs can be copied into the MP4s as "
            "they are (same codec, every step kept).",
        ),
    ] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace --out if it exists.")] = False,
    as_json: json_option("Print the summary as JSON.") = False,
):
    """Write a store as a LeRobot v3.0 dataset that lerobot's LeRobotDataset loads, with the camera geometry
    LeRobot lacks as extra per-frame features: observation.cameras.<camera>.intrinsics (K, 3x3 at the exported
    size), observation.cameras.<camera>.T_base_cam (4x4, OpenCV axes), observation.ee_pose (4x4), and
    observation.state = end-effector position + rot6d + gripper openness. Conventions are written into
    meta/info.json; see docs/sources/lerobot.md. A video store (--image-format av1|h264) exported in its own
    codec at its own rate has its GOPs copied into the MP4s packet for packet (no decode, no encode); the
    summary says per camera whether frames were copied or encoded, and why.
    """

    from ..errors import E2DataError
    from ..export.lerobot import ExportOptions, export_lerobot
    from ..selection import format_ids
    from ..store.reader import open_store
    from .selection import selected as select

    s = open_store(store)
    selected = select(s, where, episodes, split)
    if not selected:
        raise E2DataError(f"no episode of {s.path} matches the selection")
    opts = ExportOptions(
        video=video,
        fps=fps,
        action_space=action_space,
        action_horizon=action_horizon,
        action_camera=action_camera,
        targets=targets,
        cameras=split_list(cameras) or None,
        crf=crf,
        reencode=reencode,
        overwrite=overwrite,
    )

    def on_skip(index, reason):
        tagged("skipped", "yellow", f"episode {index}: {reason}")

    with progress_callback("export lerobot") as progress:  # the bar appears with the work: errors stay one line
        report = export_lerobot(s, out_dir, opts, selected, progress=progress, on_skip=on_skip)
    store_bytes = s.size_bytes()
    if as_json:
        out.print_json(
            json.dumps(
                {
                    "out": out_dir,
                    "episodes": report.episodes,
                    "frames": report.frames,
                    "fps": report.fps,
                    "bytes": report.bytes,
                    "store_bytes": store_bytes,
                    "seconds": round(report.seconds, 3),
                    "ids": report.ids,
                    "video": report.cameras,
                    "video_reasons": report.reasons,
                    "skipped": [{"episode": i, "reason": r} for i, r in report.skipped],
                }
            )
        )
    else:
        ratio = f", {report.bytes / store_bytes:.2f}x the store" if store_bytes else ""
        out.print(f"{out_dir}: {report.summary()}{ratio}", highlight=False, markup=False, soft_wrap=True)
        out.print(f"exported ids: {format_ids(report.ids)}", highlight=False, markup=False, soft_wrap=True)
        out.print(f"frames: {report.video_summary()}", highlight=False, markup=False, soft_wrap=True)
    if report.skipped:
        raise typer.Exit(3)
