"""One meaning per flag name, across every command: the table that ``tests/test_flags.py`` checks each
command's flags against and that ``docs/cli.md`` is written from (``python -m e2data.commands.flags``), and the
spellings retired for one release, each refused with a one-line hint (exit status 2).

``MEANINGS`` declares, for every long flag, its one meaning, the commands that take it (``convert *`` is every
``convert <source>``, ``eval *`` every ``eval <simulator>``), its short alias, and why the commands' defaults
differ where they do. The test fails on a flag of a command that its entry does not list (a new command that
reuses a name must mean the same thing, or pick another name), on one whose value type, short alias or default
differs between the commands that take it (unless the entry says why), on a hidden option that is not a retired
spelling, and on a retired spelling that is not refused as declared here.

Commands build their refusals with ``refusal(command, flag)`` (a hidden, eager option that exits before the
command runs); ``commands/convert.py`` adds those of each ``convert <source>`` with ``retired_parameters``.
"""

from __future__ import annotations

import fnmatch
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated

import typer

INTRO = """# Command-line flags

Every flag of every `e2data` command, once, with its one meaning and the commands that take it: a flag name
means the same thing wherever it appears. `convert *` is every `convert <source>` command, `eval *` both `eval`
commands. Generated from `e2data/commands/flags.py` (`python -m e2data.commands.flags > docs/cli.md`);
`tests/test_flags.py` checks this page and every command's flags against that table, so a new command that
reuses a flag name for something else fails there.

The names that used to mean several things:

- `--episodes` always names **store episodes** (indices and ranges such as `3,7,10:20`; indices are positions
  in the store, so they renumber after a `delete`).
- `--items` selects a conversion's **input items by position** (`0:100`: the first hundred RLDS episodes, demo
  files, LeRobot episodes...). It is `--items`, not `--input-episodes`, because an item is what the source
  lists, in its order (an RLDS episode, a demo of an HDF5 file, a task and episode index of a simulator), the
  same unit `--shard i/n` deals out, and not always one stored episode (an item can be dropped or fail).
- `--count` is **how many** episodes to generate or evaluate, `--start` the index of the first one.
- `--split` is the **store's** split (`e2data split`); `--tfds-split` the split of a TFDS source to read.
- `--workers` is **Dask** worker processes; `train`'s data-loading processes are `--loader-workers`.
- `--fps` is an export's frame rate; a source's recorded rate is `--control-freq`.
"""


@dataclass(frozen=True)
class Meaning:
    """One flag name: its meaning, the commands that take it (patterns), its short alias, and why the
    commands' defaults differ ('' = they agree)."""

    flag: str
    text: str
    commands: tuple[str, ...]
    short: str = ""
    defaults: str = ""

    def takes(self, command: str) -> bool:
        return any(fnmatch.fnmatchcase(command, c) for c in self.commands)


def _m(flag: str, text: str, commands: str, short: str = "", defaults: str = "") -> Meaning:
    return Meaning(flag, text, tuple(c.strip() for c in commands.split(",")), short, defaults)


CONVERTING = "convert *, curate"  # the shared conversion options (commands/convert.py's Common)
SELECTING = "calibrate run, curate, delete, episodes, export lerobot, stats, validate, view store"
STORE = "calibrate *, compact, curate, delete, episodes, export lerobot, info, query, split, stats, train, validate"
STORE += ", view *"
SERVE = "view episode, view store"
JSON = "calibrate *, compact, convert *, curate, delete, episodes, eval *, export lerobot, info, merge, query, split"
JSON += ", stats, train, validate"

MEANINGS: dict[str, Meaning] = {
    m.flag: m
    for m in (
        _m("--action-camera", "Camera of the camera-relative action spaces in an export.", "export lerobot"),
        _m("--action-horizon", "Future steps in an export's `action` (1 = the next step).", "export lerobot"),
        _m("--action-space", "Action space of the targets: ours, full, ee, be or ce.", "export lerobot, stats, train"),
        _m("--base-rotate", "Rotate the robot's base frame by x,y,z degrees for the evaluation.", "eval *"),
        _m("--base-shift", "Shift the robot's base frame by x,y,z metres for the evaluation.", "eval *"),
        _m("--batch-size", "Training samples per optimiser step.", "train, calibrate detector train"),
        _m("--bind", "Address the viewer's data server listens on (with --serve).", SERVE),
        _m("--by", "Unit a split hashes: episode, task or scene.", "split"),
        _m("--calibrated-only", "Keep only episodes whose cameras are all calibrated.", "curate"),
        _m("--calibration", "Folder of camera_info YAML files for the cameras.", "convert lerobot"),
        _m("--calibration-dir", "Directory of the DROID calibration release files.", "convert droid"),
        _m("--camera-serials-file", "DROID release file camera_serials.json.", "convert droid"),
        _m(
            "--cameras",
            "Cameras to use, comma-separated names.",
            "convert libero, convert maniskill, convert metaworld, convert robosuite, curate, eval *, export lerobot, "
            "stats, train, view episode, calibrate detector train",
            defaults="each source's own camera names; elsewhere none given = every camera (or the policy's)",
        ),
        _m("--checkpoint", "A run directory of `e2data train` or a checkpoint file.", "eval *", short="-c"),
        _m("--checkpoint-every", "Write the checkpoint every N training steps.", "train"),
        _m("--checks", "Run the store checks per episode and plot the failures.", "view store"),
        _m("--checksums", "Verify every frame's crc32 and each episode's content digest.", "validate"),
        _m("--compare", "Report the error against the calibration in force.", "calibrate run"),
        _m(
            "--control-freq",
            "Control steps per second (Hz) of the recording or simulation.",
            "convert maniskill, convert robosuite, eval robosuite",
            defaults="ManiSkill reads its rate from the trajectory JSON; robosuite runs at 20 Hz",
        ),
        _m("--copy", "Copy the episodes instead of referencing the inputs' segments.", "merge"),
        _m(
            "--coord-weight",
            "Weight of the detector's L1 loss on its refined peak, next to the heatmap's cross-entropy.",
            "calibrate detector train",
        ),
        _m(
            "--count",
            "How many episodes to generate (per task) or evaluate.",
            "convert metaworld, convert robosuite, eval *",
            defaults="a conversion generates 10 to start with (robosuite: with --generate only); an evaluation "
            "runs 20 for a success rate",
        ),
        _m(
            "--crf",
            "Video rate factor of the frames written (lower = better quality, more bytes).",
            f"{CONVERTING}, export lerobot",
            defaults="the store's default is the codec's (av1 30, h264 20); export lerobot's is LeRobot's",
        ),
        _m("--columns", "Columns of the episode table to print.", "episodes"),
        _m("--csv", "Print the rows as CSV.", "episodes, query"),
        _m("--decode-frames", "Which frames validate decodes: ends, all or none.", "validate"),
        _m("--depth", "Store depth when the source has it.", "convert maniskill"),
        _m("--detector", "An end-effector detector checkpoint (calibrate detector train) for PnP.", "calibrate run"),
        _m("--detections", "An .npz of 2D end-effector tracks for PnP of fixed cameras.", "calibrate run"),
        _m("--device", "Torch device: cpu or cuda.", "eval *, train"),
        _m("--disk-usage", "Also add up the size of every file of the store.", "info"),
        _m("--dry-run", "Only say what would be done.", "compact, delete"),
        _m("--duplicates", "Delete the hidden duplicate copies of episodes.", "delete"),
        _m("--ee-rotate", "Redefine the end-effector frame by x,y,z degrees for the evaluation.", "eval *"),
        _m("--encoder-checkpoint", "Pretrained image-encoder weights (a local file).", "train"),
        _m("--episode-paths-file", "DROID release file episode_id_to_path.json.", "convert droid"),
        _m("--episodes", "Store episodes: indices and ranges, e.g. 3,7,10:20 (positions in the store).", SELECTING),
        _m("--every", "Log every N-th step only.", "view episode"),
        _m("--execute", "Steps of each predicted chunk executed before predicting again.", "eval *"),
        _m("--extrinsics-file", "DROID release file cam2base_extrinsics.json.", "convert droid"),
        _m("--fixed", "Fixed cameras to calibrate (T_base_cam), comma-separated.", "calibrate run"),
        _m("--fixed-frames", "Frames of each fixed camera put into the reconstruction.", "calibrate run"),
        _m("--fps", "Frame rate of an export (a whole fraction of the store's rate).", "export lerobot"),
        _m("--frame", "Step drawn by --snapshot.", "view episode"),
        _m("--frames", "Wrist frames per episode used by the calibration.", "calibrate run"),
        _m("--freeze-encoder", "Do not train the image encoder.", "train"),
        _m("--generate", "Generate scripted demonstrations instead of replaying files.", "convert robosuite"),
        _m("--gripper-cmd", "Read the commanded gripper openness from the actions.", "convert maniskill"),
        _m("--gripper-max", "Finger-joint sum when fully open, metres.", "convert maniskill"),
        _m("--grpc-port", "Port of the viewer's data server (with --serve).", SERVE),
        _m("--hidden", "Model width.", "train"),
        _m(
            "--horizon",
            "Target chunk length H (steps k = 1..H): what a conversion stores, or how many of the stored steps "
            "stats and train use.",
            f"{CONVERTING}, stats, train",
            defaults="a conversion stores 32 steps, so stats and train (16) can use any H up to 32 without a rewrite",
        ),
        _m("--gop", "Frames per group of pictures of a video-coded store (one keyframe each).", CONVERTING),
        _m("--image-format", "Encoding of the stored frames: jpeg, png, av1 or h264.", CONVERTING),
        _m("--image-frames", "Frames per episode and camera sampled for image statistics.", "stats"),
        _m("--image-size", "Square size a network's input images are resized to.", "train, calibrate detector train"),
        _m("--frames-per-episode", "Frames sampled from each episode.", "calibrate detector train"),
        _m("--group-by", "SQL expression whose value groups episodes sharing a fixed camera.", "calibrate run"),
        _m(
            "--fit-track-scale",
            "Take the scale error of every detected track about its own middle out of a pooled solve.",
            "calibrate run",
        ),
        _m("--max-std-deg", "Largest 1-sigma camera rotation a calibration may have, degrees.", "calibrate run"),
        _m("--max-std-mm", "Largest 1-sigma camera position a calibration may have, mm.", "calibrate run"),
        _m("--min-confidence", "Drop detections less confident than this.", "calibrate run"),
        _m("--include-uncalibrated", "Also train on uncalibrated cameras (placeholder poses).", "train"),
        _m(
            "--init",
            "Start a new training run from another run's weights and target normalisation (fresh optimiser).",
            "train",
        ),
        _m(
            "--input",
            "The source data to convert (a file, folder or dataset directory).",
            "convert custom, convert droid, convert lerobot, convert libero, convert maniskill, convert rlds, "
            "convert robosuite",
            short="-i",
        ),
        _m("--inspect", "Print the dataset's features and a spec skeleton, then exit.", "convert rlds"),
        _m(
            "--instruction",
            "Use this instruction for every episode.",
            "convert custom, convert lerobot, convert maniskill, convert robosuite, eval *",
        ),
        _m("--instructions", "A file mapping env id to instruction.", "convert maniskill"),
        _m("--intrinsics", "Calibration intrinsics: known (the store's K) or estimate.", "calibrate run"),
        _m("--intrinsics-file", "DROID release file intrinsics.json.", "convert droid"),
        _m("--items", "Input items of a conversion by position in the source's order, e.g. 0:100.", "convert *"),
        _m("--jpeg-quality", "JPEG quality when encoding frames.", CONVERTING),
        _m("--json", "Print the command's result as JSON on stdout (messages stay on stderr).", JSON),
        _m("--keep-failures", "Keep demos whose replay does not succeed.", "convert libero"),
        _m("--keep-noops", "Keep no-op actions instead of skipping them.", "convert libero"),
        _m("--keep-ranges", "DROID release file keep_ranges_1_0_1.json.", "convert droid"),
        _m("--language-file", "DROID release file droid_language_annotations.json.", "convert droid"),
        _m("--loader-workers", "Data-loading worker processes of the training loader.", "train"),
        _m("--lr", "Learning rate after warm-up.", "train"),
        _m("--lr-schedule", "Learning-rate schedule after warm-up: constant or cosine.", "train"),
        _m(
            "--mask-robot",
            "Fill the robot's pixels (its stored robot_mask) of every training image: none, arm or robot.",
            "train",
        ),
        _m("--max-cameras", "Cameras per training sample when --cameras is not given.", "train"),
        _m("--max-residual-deg", "Calibration gate: hand-eye rotation residual RMS, degrees.", "calibrate run"),
        _m("--max-residual-mm", "Calibration gate: hand-eye translation residual RMS, millimetres.", "calibrate run"),
        _m(
            "--max-state-error",
            "Drop demos whose replay leaves the recorded states by more than this.",
            "convert libero",
        ),
        _m(
            "--max-steps",
            "Step limit of one simulated episode.",
            "convert metaworld, convert robosuite, eval *",
            defaults="an expert's demonstration ends at its success (plus --steps-after-success), so a conversion's "
            "limit only stops a stuck expert; an evaluation's is the policy's budget per task",
        ),
        _m("--min-age", "Leave segments younger than this many seconds alone.", "compact"),
        _m("--min-steps", "Drop episodes shorter than this.", "curate"),
        _m("--min-visible", "Fraction of steps the end-effector must project into each fixed camera.", "validate"),
        _m("--mode", "LIBERO conversion: sim (replay) or direct (the files' frames).", "convert libero"),
        _m("--name", "Name of the split.", "split"),
        _m("--no-fsync", "Commit without flushing to the disk first (scratch stores).", CONVERTING),
        _m("--no-sim", "Same as --mode direct.", "convert libero"),
        _m(
            "--out",
            "Where the command writes its result: a store, a run directory, a dataset folder.",
            "convert *, curate, eval *, export lerobot, merge, train, calibrate detector train",
            short="-o",
            defaults="each command's own kind of result (store.zarr, runs/policy, beside the checkpoint, or required)",
        ),
        _m("--overwrite", "Replace --out if it exists.", "export lerobot"),
        _m("--pose-source", "Which camera pose to trust: check, extrinsic_cv or cam2world_gl.", "convert maniskill"),
        _m("--pose-tol-m", "Agreement tolerance of the camera positions, metres.", "convert maniskill"),
        _m("--pose-tol-rad", "Agreement tolerance of the camera rotations, radians.", "convert maniskill"),
        _m("--precision", "Training precision: auto, fp32, bf16 or fp16.", "train"),
        _m("--randomize-camera", "Draw the agentview camera pose per episode.", "convert robosuite, eval robosuite"),
        _m("--randomize-start", "Draw the end-effector's start per episode (metres per axis).", "convert robosuite"),
        _m(
            "--reencode",
            "Decode and encode a video store's frames instead of copying its GOPs.",
            "curate, export lerobot, merge",
        ),
        _m("--recompute", "Compute the statistics again even when stored ones match.", "stats"),
        _m("--replace", "Replace a named split that already exists.", "split"),
        _m("--resize", "Re-encode frames to fit SxS pixels (K scaled exactly).", "curate"),
        _m("--resume", "Continue the run in --out from its last checkpoint.", "train"),
        _m("--robot", "The robot arm to simulate.", "convert robosuite, eval robosuite"),
        _m(
            "--robot-mask",
            "Also render and store each camera's robot mask (labels 0 scene, 1 arm, 2 gripper).",
            "convert libero, convert metaworld, convert robosuite",
        ),
        _m("--robots", "Keep these robots (comma-separated).", "curate"),
        _m("--save", "Write the recording to this .rrd file instead of opening a viewer.", SERVE),
        _m("--scheduler", "Dask scheduler address to shard the run across machines.", CONVERTING),
        _m(
            "--seed",
            "Seed of the command's randomness.",
            "calibrate run, convert metaworld, convert libero, convert robosuite, eval *, split, train, "
            "calibrate detector train",
            defaults="eval's 1 draws variations a default conversion (seed 0) did not train on; --seed 0 "
            "reproduces them",
        ),
        _m("--serve", "Serve rerun's web viewer on a local port and wait.", SERVE),
        _m("--settle-steps", "No-op steps after setting the initial state.", "convert libero"),
        _m("--shard", "Convert only part i of n (i/n) of the input items.", CONVERTING),
        _m(
            "--size",
            "Render size of the simulator's cameras, pixels (square).",
            "convert metaworld, convert libero, convert robosuite, eval *",
            defaults="each simulator's usual size; an evaluation renders at the training store's",
        ),
        _m("--snapshot", "Also draw step --frame of every camera into this PNG.", "view episode"),
        _m("--sources", "Keep these sources (comma-separated).", "curate"),
        _m(
            "--spec",
            "The spec mapping a dataset onto the store (a YAML file or a shipped name).",
            "convert custom, convert lerobot, convert rlds",
        ),
        _m(
            "--split",
            "Only this part of the store's split (e2data split): train, val or test.",
            SELECTING.replace("calibrate run, ", "") + ", train",
        ),
        _m(
            "--start",
            "Index of the first episode generated or evaluated.",
            "convert metaworld, convert robosuite, eval *",
        ),
        _m(
            "--steps",
            "Total optimiser steps.",
            "train, calibrate detector train",
            defaults="each network's own: the policy 2000, the end-effector detector 1500",
        ),
        _m(
            "--steps-after-success",
            "Steps recorded after the first success.",
            "convert metaworld, convert robosuite",
            defaults="about a fifth of a second of Meta-world's 80 Hz, half a second of robosuite's 20 Hz",
        ),
        _m("--steps-per-episode", "Consecutive training samples drawn from one episode.", "train"),
        _m("--store", "The store to read: a path or URL.", STORE, short="-s"),
        _m("--strict", "Stop at the first bad episode instead of reporting and skipping it.", CONVERTING),
        _m("--stride", "Steps between consecutive targets.", CONVERTING),
        _m("--success-only", "Only successful episodes.", f"{CONVERTING}, train"),
        _m("--suite", "The LIBERO suite of the input files.", "convert libero"),
        _m("--superset-file", "DROID release file cam2base_extrinsic_superset.json.", "convert droid"),
        _m("--targets", "Add the camera-frame targets as export features.", "export lerobot"),
        _m(
            "--task",
            "The simulator task.",
            "convert robosuite, eval *",
            defaults="each simulator's own first task",
        ),
        _m(
            "--tasks",
            "Tasks, comma-separated: those to generate, or to keep.",
            "convert metaworld, curate",
            defaults="a conversion generates pick-place-v3; curate keeps every task",
        ),
        _m("--tcp-offset", "Move the end-effector this many metres along the flange +z axis.", "convert droid"),
        _m("--test", "Fraction of the split's test part.", "split"),
        _m("--tfds-split", "The TFDS split of a source dataset to read.", "convert droid, convert rlds"),
        _m(
            "--threads",
            "Torch CPU threads (0 or none given = torch's default).",
            "eval *, train, calibrate detector train",
            defaults="the same default (torch's) spelled 0 or None",
        ),
        _m("--trim-idle", "Drop idle steps.", "curate"),
        _m("--undo", "Restore deleted episodes instead.", "delete"),
        _m(
            "--upright",
            "Turn upside-down cameras upright (180 deg about the optical axis, K and pose adjusted).",
            "convert metaworld, curate",
            defaults="a render is made upright at no cost; curate's rotation re-encodes every frame, so it is asked "
            "for",
        ),
        _m("--val", "Fraction of the split's validation part.", "split"),
        _m("--val-every", "Validate every N training steps.", "train"),
        _m("--val-fraction", "Fraction of episodes held out for validation when no --split is given.", "train"),
        _m("--video", "Video codec of an export: av1, h264 or none.", "export lerobot"),
        _m("--videos", "Write an mp4 of the first N rollouts.", "eval *"),
        _m("--warmup", "Linear learning-rate warm-up steps.", "train"),
        _m("--web-port", "HTTP port of the web viewer (with --serve).", SERVE),
        _m("--weights", "Mixture weights, one per store.", "train"),
        _m(
            "--where",
            "SQL condition over the episode table (`e2data episodes --help`).",
            f"{SELECTING}, split, train, calibrate detector train",
        ),
        _m("--workers", "Dask worker processes (1 = in this process).", f"{CONVERTING}, stats"),
        _m("--wrist", "The wrist camera to calibrate (its mount T_ee_cam).", "calibrate run"),
        _m("--wrist-mount", "Wrist mount: estimate it, or trust the stored one (known).", "calibrate run"),
        _m("--write", "Store the calibration as a new version and recompute targets.", "calibrate run"),
    )
}


# ---------------------------------------------------------------- spellings retired for one release
def _count(value: str) -> str:
    """The --count/--start spelling of an old count-or-range ('3' -> '--count 3', '5:10' -> '--start 5 --count 5')."""
    a, colon, b = value.partition(":")
    try:
        start, stop = (int(a or 0), int(b)) if colon else (0, int(a))
    except ValueError:
        return "--count N (and --start A for the first index)"
    return f"--count {stop}" if start == 0 else f"--start {start} --count {stop - start}"


@dataclass(frozen=True)
class Retired:
    """A spelling that meant something else: refused on ``commands`` (patterns) with ``hint(value)``."""

    flag: str
    commands: tuple[str, ...]
    hint: Callable[[str], str]


STORE_EPISODES = "--episodes now names store episodes"
RETIRED: tuple[Retired, ...] = (
    Retired(
        "--episodes",
        ("convert metaworld",),
        lambda v: f"{STORE_EPISODES}; use {_count(v)} for how many to generate per task",
    ),
    Retired(
        "--episodes",
        ("convert robosuite",),
        lambda v: f"{STORE_EPISODES}; use --items {v} for a replay's demos by position, or {_count(v)} with --generate",
    ),
    Retired("--episodes", ("convert *",), lambda v: f"{STORE_EPISODES}; use --items {v} for input items by position"),
    Retired("--episodes", ("eval *",), lambda v: f"{STORE_EPISODES}; use {_count(v)} for how many to evaluate"),
    Retired(
        "--split",
        ("convert droid", "convert rlds"),
        lambda v: f"--split now names the store's split (e2data split); use --tfds-split {v} for the TFDS split",
    ),
    Retired(
        "--fps",
        ("convert maniskill",),
        lambda v: f"--fps names an export's frame rate; use --control-freq {v} for the recording's control rate",
    ),
    Retired(
        "--episode",
        ("calibrate run",),
        lambda v: f"--episode is retired; use --episodes {v} (each selected episode is calibrated separately)",
    ),
    Retired(
        "--workers",
        ("train",),
        lambda v: f"--workers names Dask worker processes; use --loader-workers {v} for the data-loading workers",
    ),
)


def retired(command: str, flag: str) -> Retired | None:
    """The retired spelling ``flag`` of ``command`` (the first entry that matches), or None."""
    return next(
        (r for r in RETIRED if r.flag == flag and any(fnmatch.fnmatchcase(command, c) for c in r.commands)), None
    )


def refusal(command: str, flag: str):
    """The hidden option that refuses the retired ``flag`` of ``command``: given any value, it prints its hint
    as one line and exits with status 2 before the command runs (eager: before other options are checked)."""
    from .common import fail

    entry = retired(command, flag)
    if entry is None:
        raise KeyError(f"{command} {flag}: not a retired spelling (declare it in RETIRED)")

    def refuse(value: str | None):
        if value is not None:
            fail(entry.hint(value), code=2)
        return value

    return Annotated[str | None, typer.Option(flag, hidden=True, is_eager=True, expose_value=False, callback=refuse)]


def retired_parameters(command: str) -> list[inspect.Parameter]:
    """The refusals of ``command`` as parameters of a generated command, one per retired flag that matches."""
    names = sorted({r.flag for r in RETIRED if retired(command, r.flag)})
    return [
        inspect.Parameter(
            "retired_" + f[2:].replace("-", "_"),
            inspect.Parameter.KEYWORD_ONLY,
            default=None,
            annotation=refusal(command, f),
        )
        for f in names
    ]


# ---------------------------------------------------------------- docs/cli.md
def markdown() -> str:
    """docs/cli.md: the intro, every flag with its meaning and commands, the defaults that differ and why, and
    the retired spellings."""
    lines = [INTRO, "## Every flag", "", "| flag | meaning | commands |", "|---|---|---|"]
    for m in sorted(MEANINGS.values(), key=lambda m: m.flag):
        name = f"`{m.flag}`" + (f", `{m.short}`" if m.short else "")
        commands = ", ".join(f"`{c}`" for c in m.commands)
        lines.append(f"| {name} | {m.text} | {commands} |")
    lines += ["", "## Defaults that differ between commands, and why", "", "| flag | why |", "|---|---|"]
    lines += [f"| `{m.flag}` | {m.defaults} |" for m in sorted(MEANINGS.values(), key=lambda m: m.flag) if m.defaults]
    lines += [
        "",
        "## Retired spellings",
        "",
        "Refused for one release with this one-line hint (exit status 2), then unknown options. The first row",
        "that matches a command applies (`convert *`: the other sources).",
        "",
        "| commands | flag | the hint, for `FLAG VALUE` |",
        "|---|---|---|",
    ]
    lines += [f"| {', '.join(f'`{c}`' for c in r.commands)} | `{r.flag}` | {r.hint('VALUE')} |" for r in RETIRED]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(markdown(), end="")
