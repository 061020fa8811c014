"""The embodiment-transfer table of ``embodiment_transfer.py``: its rows and cells, where each cell's result lives
in a --work directory, and the Markdown it becomes.

A row is an action space trained one way (a ``Variant``: UR5e only or multi-arm pretraining, with or without a
robot mask); a cell is one closed-loop evaluation of that row's policy (``CELLS``). Every phase writes its own
artifact in --work (a store's ``<robot>.zarr.json``, a run's ``bench.json``, an evaluation's ``results.json``),
so :func:`collect` rebuilds the whole summary from the directory alone: a cell without its artifact is "not run",
one with fewer episodes than asked says how many ran. Standard library only (``--report-only`` imports nothing
heavy).
"""

from __future__ import annotations

import fnmatch
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

MAIN_SPACES = ("ours", "be")  # every variant; "ee" and "ce" are run for the best variant of "ours" only
BEST_SPACES = ("ee", "ce")
MASKS = ("none", "arm", "robot")  # DataConfig.mask_robot: nothing, the arm's links (not the gripper), the robot
SOURCE = "UR5e"  # the arm the table's policies are trained (or fine-tuned) on
# (summary key, directory suffix, column title; {target} is the new arm)
CELLS = (
    ("eval_source", "ur5e", "UR5e"),
    ("eval_frames", "frames", "UR5e, frames changed"),
    ("eval_zero_shot", "zero-shot", "zero-shot {target} (frames changed)"),
    ("eval_few_shot", "few-shot", "few-shot {target} (fine-tuned on its {fewshot} demos)"),
)
# (phase key, column title) of the CPU-time table, in the order a row runs them
PHASES = (
    ("pretrain", "pretrain (mixture)"),
    ("train", "train on UR5e"),
    ("eval_source", "eval UR5e"),
    ("eval_zero_shot", "zero-shot"),
    ("eval_frames", "frames changed"),
    ("finetune", "fine-tune on {target}"),
    ("eval_few_shot", "few-shot"),
)
TABLE_BEGIN, TABLE_END = "<!-- embodiment_transfer:table -->", "<!-- /embodiment_transfer:table -->"


@dataclass(frozen=True)
class Variant:
    """How a row's policy is trained: on the UR5e store alone, or pretrained on the mixture of the pool arms'
    stores and the UR5e store (equal weights per store) and then fine-tuned on the UR5e store; ``mask`` is the
    robot mask filled in every training and evaluation image (``DataConfig.mask_robot``)."""

    pretrain: bool
    mask: str = "none"

    @property
    def name(self) -> str:
        return ("pretrain" if self.pretrain else "ur5e") + ("" if self.mask == "none" else f"-{self.mask}")

    @property
    def label(self) -> str:
        return ("multi-arm pretrain" if self.pretrain else "UR5e only") + (
            "" if self.mask == "none" else f" + {self.mask} mask"
        )

    @classmethod
    def parse(cls, name: str) -> Variant:
        kind, _, mask = name.partition("-")
        if kind not in ("ur5e", "pretrain") or (mask or "none") not in MASKS:
            raise ValueError(f"variant {name!r}: expected ur5e or pretrain, optionally -arm or -robot")
        return cls(kind == "pretrain", mask or "none")


@dataclass(frozen=True)
class Row:
    """One row of the table: ``space`` trained as ``variant``. The rows of "ee" and "ce" have the variant
    ``None`` until the best variant of "ours" is known (``key`` then reads "ee/best")."""

    space: str
    variant: Variant | None

    @property
    def key(self) -> str:
        return f"{self.space}/{self.variant.name if self.variant else 'best'}"


def variants(masks: list[str], pool: list[str]) -> list[Variant]:
    """The variants in the order they run (the most informative first): the masked UR5e-only ones (need no
    pool), the masked pretrained ones, the unmasked pretrained one, and last the unmasked UR5e-only one (today's
    configuration, measured before); without a pool no pretrained variant."""
    masked = [m for m in masks if m != "none"]
    order = [Variant(False, m) for m in masked]
    if pool:
        order += [Variant(True, m) for m in masked] + ([Variant(True)] if "none" in masks else [])
    return order + ([Variant(False)] if "none" in masks else [])


def display_order(found: list[Variant]) -> list[Variant]:
    """Variants in the table's order: UR5e only before pretraining, unmasked before masked."""
    return sorted(found, key=lambda v: (v.pretrain, MASKS.index(v.mask)))


def rows(masks: list[str], pool: list[str], only: str = "*") -> list[Row]:
    """The rows in the order they run, filtered by ``only`` (comma-separated shell patterns over the row keys,
    e.g. ``ours/*``, ``*/pretrain-arm``, ``ee/best``)."""
    order = [Row(s, v) for s in MAIN_SPACES for v in variants(masks, pool)] + [Row(s, None) for s in BEST_SPACES]
    patterns = [p.strip() for p in only.split(",") if p.strip()]
    return [r for r in order if any(fnmatch.fnmatchcase(r.key, p) for p in patterns)]


# --------------------------------------------------------------------------- where a --work directory keeps what
def store_path(work: Path, robot: str) -> Path:
    return work / f"{robot.lower()}.zarr"


def store_info_path(work: Path, robot: str) -> Path:
    """The store's generation record (written when its generation finished: episodes, steps, masks, CPU)."""
    return work / f"{robot.lower()}.zarr.json"


def pretrain_dir(work: Path, space: str, mask: str) -> Path:
    return work / ("pretrain-" + space + ("" if mask == "none" else f"-{mask}"))


def run_dir(work: Path, space: str, variant: Variant) -> Path:
    """The policy evaluated on UR5e and zero-shot (trained on UR5e, or pretrained and fine-tuned on UR5e)."""
    return work / f"run-{space}-{variant.name}"


def fewshot_dir(work: Path, space: str, variant: Variant) -> Path:
    return work / f"run-{space}-{variant.name}-fewshot"


def eval_dir(work: Path, space: str, variant: Variant, cell: str) -> Path:
    suffix = dict((key, s) for key, s, _ in CELLS)[cell]
    return work / f"eval-{space}-{variant.name}-{suffix}"


def best_path(work: Path) -> Path:
    """The variant chosen for "ee" and "ce" (kept: a later invocation evaluates the same one)."""
    return work / "best.json"


def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def write_json(path: Path, value: dict) -> None:
    """Atomically (a reader never sees half a file; a killed writer leaves the previous one)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(value, indent=2))
    tmp.replace(path)


# --------------------------------------------------------------------------- results
def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The 95 % Wilson score interval of k successes in n trials (z = the normal's 97.5 % quantile)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def cell_text(result: dict | None, asked: int) -> str:
    """``k/n (lo-hi %)``, the 95 % Wilson interval; "not run" without a result; a cell still filling says how
    many of the asked episodes ran."""
    if not result or not result.get("successes_by_episode"):
        return "not run"
    done = result["successes_by_episode"][:asked]
    k, n = int(sum(done)), len(done)
    lo, hi = wilson(k, n)
    text = f"{k}/{n} ({100 * lo:.0f}-{100 * hi:.0f} %)"
    return text if n >= asked else f"{text}, {n} of {asked} run"


def best_variant(work: Path, args: dict) -> tuple[Variant | None, str]:
    """The variant of "ours" that ee/ce are run for: the one with the most zero-shot successes, then few-shot,
    then UR5e successes (a tie: the earlier in the table). Only variants whose three cells are complete count.
    Returns (variant or None, why)."""
    scored = []
    for variant in display_order(variants(args["mask_robot"].split(","), pool_of(args))):
        counts = []
        for cell in ("eval_zero_shot", "eval_few_shot", "eval_source"):
            result = read_json(eval_dir(work, "ours", variant, cell) / "results.json")
            done = (result or {}).get("successes_by_episode", [])
            if len(done) < args["eval_episodes"] and not (cell == "eval_few_shot" and args["no_few_shot"]):
                break
            counts.append(sum(done[: args["eval_episodes"]]))
        else:
            scored.append((tuple(-c for c in counts), len(scored), variant))
    if not scored:
        return None, "no variant of ours has its zero-shot, few-shot and UR5e cells complete"
    counts, _, variant = min(scored)
    return variant, f"most ours successes zero-shot, then few-shot, then on UR5e ({'/'.join(str(-c) for c in counts)})"


def pool_of(args: dict) -> list[str]:
    return [r for r in args["pretrain_robots"].split(",") if r]


def row_variant(work: Path, row: Row) -> Variant | None:
    """The row's variant; for ee/ce the recorded best one (None before it is chosen)."""
    if row.variant is not None:
        return row.variant
    chosen = read_json(best_path(work))
    return Variant.parse(chosen["variant"]) if chosen else None


def collect(work: Path, args: dict) -> dict:
    """The summary of --work from its artifacts: per store its generation record, per row its cells and the
    CPU and wall seconds of each phase (summed over the invocations that worked on it)."""
    pool = pool_of(args)
    robots = [SOURCE, *pool] + ([] if args["no_few_shot"] else [args["target"]])
    summary: dict = {"args": args, "data": {}, "rows": {}}
    for robot in robots:
        info = read_json(store_info_path(work, robot))
        if info:
            summary["data"][robot] = info
    chosen = read_json(best_path(work))
    if chosen:
        summary["best"] = chosen
    for row in rows(args["mask_robot"].split(","), pool):
        variant = row_variant(work, row)
        entry: dict = {"space": row.space, "variant": variant.name if variant else None, "cells": {}, "phases": {}}
        if variant is not None:
            runs = {"train": run_dir(work, row.space, variant), "finetune": fewshot_dir(work, row.space, variant)}
            if variant.pretrain:
                runs["pretrain"] = pretrain_dir(work, row.space, variant.mask)
            for phase, path in runs.items():
                record = read_json(path / "bench.json")
                if record:
                    entry["phases"][phase] = record
            for cell, _, _ in CELLS:
                result = read_json(eval_dir(work, row.space, variant, cell) / "results.json")
                if result:
                    entry["cells"][cell] = result
                    entry["phases"][cell] = {k: result[k] for k in ("cpu_s", "wall_s")}
        summary["rows"][row.key] = entry
    return summary


# --------------------------------------------------------------------------- Markdown
def _display_key(entry: dict) -> tuple:
    """A summary row's place in the table: by action space, then UR5e only before pretraining, unmasked first."""
    variant = Variant.parse(entry["variant"]) if entry["variant"] else None
    return (MAIN_SPACES + BEST_SPACES).index(entry["space"]), (
        variant.pretrain,
        MASKS.index(variant.mask),
    ) if variant else (2, 0)


def _seconds(record: dict | None) -> str:
    return f"{record['cpu_s']:.0f}" if record else "not run"


def table(summary: dict) -> str:
    """The settings, the success table (one row per space and variant, counts with 95 % Wilson intervals) and the
    CPU seconds of every phase."""
    args, data = summary["args"], summary.get("data", {})
    target, pool = args["target"], pool_of(args)
    fmt = {"target": target, "fewshot": args["fewshot_episodes"]}
    lines = [
        "| action space | training | " + " | ".join(t.format(**fmt) for _, _, t in CELLS) + " |",
        "|---|---|" + "---|" * len(CELLS),
    ]
    masks = args["mask_robot"].split(",")
    masked_rows = any(m != "none" for m in masks)
    entries = dict(sorted(summary.get("rows", {}).items(), key=lambda item: _display_key(item[1])))
    for space in MAIN_SPACES + BEST_SPACES:
        for key, entry in entries.items():
            if entry["space"] != space:
                continue
            if entry["variant"] is None:
                label = "best variant of ours (not chosen yet)"
            else:
                label = Variant.parse(entry["variant"]).label + (" (best of ours)" if space in BEST_SPACES else "")
            cells = [cell_text(entry["cells"].get(c), args["eval_episodes"]) for c, _, _ in CELLS]
            if args["no_few_shot"]:
                cells[-1] = "not asked (--no-few-shot)"
            lines.append(f"| {space} | {label} | " + " | ".join(cells) + " |")
    cpu = [
        "| row | " + " | ".join(t.format(**fmt) for _, t in PHASES) + " |",
        "|---|" + "---|" * len(PHASES),
    ]
    for key, entry in entries.items():
        pretrained = entry["variant"] is not None and Variant.parse(entry["variant"]).pretrain
        cells = [_seconds(entry["phases"].get(p)) if p != "pretrain" or pretrained else "" for p, _ in PHASES]
        cpu.append(f"| {key} | " + " | ".join(cells) + " |")
    generated = "; ".join(
        f"{robot} {info['episodes']} of {info['asked']} episodes ({info['steps']} steps, masks "
        f"{'recorded' if info['masks'] else 'not recorded'}) {info['cpu_s']:.0f} s"
        for robot, info in data.items()
    )
    total = sum(info["cpu_s"] for info in data.values()) + sum(
        p["cpu_s"] for e in entries.values() for p in e["phases"].values()
    )
    best = summary.get("best")
    settings = (
        f"Task {args['task']}. Stores (seed 0, agentview randomised per episode"
        + (
            f", the EE's start drawn per episode within {args['randomize_start']} m per axis of the arm's reset pose"
            if args.get("randomize_start")
            else ""
        )
        + (", robot masks recorded in every store: masked and unmasked rows share them" if masked_rows else "")
        + f"): {args['episodes']} scripted UR5e episodes, "
        f"{args.get('pool_episodes') or args['episodes']} of each pretraining arm ({', '.join(pool) or 'none'}), "
        f"{args['fewshot_episodes']} of {target} recorded in the changed frames; only successful episodes are kept. "
        f"UR5e only: {args['steps']} steps on the UR5e store. Multi-arm pretrain: {args['pretrain_steps']} steps "
        f"on the mixture of the {len(pool)} pool stores and the UR5e store (equal weights per store; the pool never "
        f"holds {target}), then {args['pretrain_finetune_steps']} steps on the UR5e store from its weights and "
        f"normalisation with a fresh optimiser (TrainConfig.init) at lr {args['pretrain_finetune_lr']}. Every run: "
        f"batch {args['batch_size']}, lr {args['lr']} (unless said), 100 warm-up steps, {args['lr_schedule']} "
        f"schedule, training seed 0, cameras {args['cameras']} at "
        f"{args['size']} px, model input {args['image_size']} px, horizon {args['horizon']}, reference camera "
        + ("random per sample" if args["random_reference"] else args["cameras"].split(",")[0])
        + f". Masks: {', '.join(masks)} (arm: the arm's links, mount and base filled, the gripper kept; robot: "
        f"the gripper too), in training and, rendered live, in evaluation. Few-shot: {args['finetune_steps']} "
        f"steps on the {target} store from the row's run's weights and normalisation with a fresh optimiser at lr "
        f"{args.get('finetune_lr', 2e-4)} (warm-up, cosine). "
        f"Evaluation: simulator seed 1 (unseen scenes and camera draws), {args['eval_episodes']} episodes per cell "
        f"(at most {args['max_steps']} steps, {args['execute']} executed per prediction); frames changed: base "
        f"shifted {args['base_shift']} m, rotated {args['base_rotate']} deg, EE rotated {args['ee_rotate']} deg. "
        "Cells: successes/episodes (95 % Wilson interval). "
        + (
            f"ee and ce are run for the best variant of ours ({best['variant']}: {best['why']})."
            if best
            else "ee and ce are run for the best variant of ours: the most zero-shot successes, then few-shot, "
            "then UR5e successes."
        )
    )
    return "\n".join(
        [
            settings,
            "",
            *lines,
            "",
            f"CPU seconds per phase ({args['jobs']} job(s), {args['threads']} torch thread(s) each; a phase resumed "
            "over several invocations adds up):",
            "",
            *cpu,
            "",
            f"Generation CPU seconds: {generated or 'not run'}. Total CPU of the phases so far: {total / 3600:.2f} h "
            "(each worker process's start-up not counted).",
        ]
    )


def write_train_md(path: Path, text: str, command: str) -> None:
    """Replace the table between ``TABLE_BEGIN`` and ``TABLE_END`` in docs/train.md with ``text``."""
    doc = path.read_text()
    pattern = re.compile(re.escape(TABLE_BEGIN) + ".*?" + re.escape(TABLE_END), re.S)
    if not pattern.search(doc):
        raise SystemExit(f"{path}: no {TABLE_BEGIN} ... {TABLE_END} section to rewrite")
    new = f"{TABLE_BEGIN}\n`{command}`\n\n{text.rstrip()}\n{TABLE_END}"
    path.write_text(pattern.sub(lambda _: new, doc, count=1))
