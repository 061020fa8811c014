"""LIBERO demo files: which files an ``--input`` names and the file-level facts of one file.

A LIBERO file is ``<TASK>_demo.hdf5`` in the robosuite layout (``robosuite_hdf5``) with LIBERO's ``data``
attributes (LIBERO ``scripts/create_dataset.py``): JSON strings ``problem_info`` (``language_instruction``)
and ``env_args`` (``env_kwargs`` with ``control_freq``, ``controller_configs``, cameras), the task's BDDL text
``bddl_file_content`` and ``macros_image_convention`` ("opengl": frames stored bottom row first).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import E2DataError
from .base import as_text
from .robosuite_hdf5 import attr_json


def language_from_name(stem: str) -> str:
    """Fallback instruction from a file name: strip ``<SCENE>_SCENE<n>_`` and ``_demo``, underscores -> spaces."""
    base = stem.removesuffix("_demo")
    base = re.sub(r"^[A-Z_]+_SCENE\d+_", "", base)
    return base.replace("_", " ")


def task_name_of(path: Path) -> str:
    return path.stem.removesuffix("_demo")


def list_demo_files(path: str) -> list[Path]:
    p = Path(path).expanduser()
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(p.glob("*_demo.hdf5")) or sorted(p.glob("*.hdf5"))
        if not files:
            raise E2DataError(f"--input {path}: no *_demo.hdf5 files in this folder")
        return files
    raise E2DataError(
        f"--input {path}: no such file or folder (expected a LIBERO *_demo.hdf5 file or a folder of them)"
    )


@dataclass
class FileInfo:
    path: Path
    task: str
    language: str
    problem_info: dict
    env_args: dict
    bddl_content: str | None
    image_convention: str
    control_freq: float

    @property
    def env_kwargs(self) -> dict:
        kwargs = self.env_args.get("env_kwargs", {})
        return kwargs if isinstance(kwargs, dict) else {}


def read_file_info(path: Path) -> FileInfo:
    import h5py

    with h5py.File(path, "r") as f:
        attrs = f["data"].attrs
        problem_info, env_args = attr_json(attrs, "problem_info"), attr_json(attrs, "env_args")
        language = problem_info.get("language_instruction") or language_from_name(path.stem)
        kwargs = env_args.get("env_kwargs", {}) if isinstance(env_args.get("env_kwargs"), dict) else {}
        return FileInfo(
            path=path,
            task=task_name_of(path),
            language=str(language),
            problem_info=problem_info,
            env_args=env_args,
            bddl_content=as_text(attrs.get("bddl_file_content")),
            image_convention=as_text(attrs.get("macros_image_convention")) or "opengl",
            control_freq=float(kwargs.get("control_freq", 20) or 20),
        )
