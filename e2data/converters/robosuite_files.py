"""robosuite and robomimic demonstration files: which files an ``--input`` names, what environment wrote them,
and each demo's own model XML.

Layouts (robosuite ``scripts/collect_human_demonstrations.py`` ``gather_demonstrations_as_hdf5``; robomimic's
dataset docs): ``data`` attributes ``env`` (environment name), ``env_info`` (JSON: ``robots``,
``controller_configs`` and other ``robosuite.make`` arguments), ``repository_version`` (the robosuite version
that wrote the file), ``date``, ``time``; robomimic files carry ``env_args`` (JSON: ``env_name``, ``type`` 1 =
robosuite, ``env_kwargs``, optionally ``env_version``) instead. Per ``demo_<N>``: ``states`` (T, 1+nq+nv),
``actions`` (T, A) where ``states[k]`` is the state *before* ``actions[k]`` (the gatherer drops the state after
the last action), and ``model_file``: the scene XML inline (robosuite >= 1.2, robomimic) or, in robosuite 1.0
and 1.1 files, the name of ``models/<model_file>`` beside the HDF5. robosuite 0.x files have no ``env_info``
(only ``env``, e.g. ``SawyerLift``) and no ``actions``; no installed environment exists for them
(``DemoFile.env_refused``): ``robosuite_model`` replays them from their own model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import E2DataError, EpisodeError
from .base import as_text
from .robosuite_hdf5 import attr_json

LANGUAGE_ATTRS = ("language_instruction", "lang", "instruction")


def list_files(path: str) -> list[Path]:
    p = Path(path).expanduser()
    if p.is_file():
        return [p]
    if p.is_dir():
        files = sorted(p.glob("*.hdf5")) or sorted(p.glob("*/*.hdf5"))
        if not files:
            raise E2DataError(f"--input {path}: no .hdf5 files in this folder (or its sub-folders)")
        return files
    raise E2DataError(
        f"--input {path}: no such file or folder (expected a robosuite or robomimic demo.hdf5 or a folder of them)"
    )


@dataclass
class DemoFile:
    """File-level facts: the environment to build (name, robots, controller config, other arguments), the
    robosuite version that wrote it (None when unknown), the instruction stored in it (None when none)."""

    path: Path
    env_name: str
    env_kwargs: dict
    version: str | None
    language: str | None
    layout: str  # "robosuite" | "robomimic"
    # why the installed environment is not tried (a robosuite 0.x file, or an earlier demo of this file that
    # the environment could not take); None: it is
    env_refused: str | None = None

    @property
    def control_freq(self) -> float:
        return float(self.env_kwargs.get("control_freq", 20) or 20)

    def describe_version(self) -> str:
        return f"robosuite {self.version}" if self.version else "an unknown robosuite version"


def read_demo_file(path: Path) -> DemoFile:
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise E2DataError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        if "data" not in f:
            raise E2DataError(f"{path}: expected a robosuite demo file with a 'data' group")
        attrs = f["data"].attrs
        env_args, env_info = attr_json(attrs, "env_args"), attr_json(attrs, "env_info")
        version = as_text(attrs.get("repository_version"))
        language = next((as_text(attrs.get(a)) for a in LANGUAGE_ATTRS if attrs.get(a) is not None), None)
        if env_args:
            kwargs = env_args.get("env_kwargs") if isinstance(env_args.get("env_kwargs"), dict) else {}
            if env_args.get("type", 1) != 1:
                raise E2DataError(
                    f"{path}: env_args type {env_args.get('type')!r} is not a robosuite environment (type 1)"
                )
            name, layout = env_args.get("env_name"), "robomimic"
            version = version or as_text(env_args.get("env_version"))
            language = language or as_text(env_args.get("env_lang"))
        elif env_info:
            kwargs, layout = dict(env_info), "robosuite"
            name = kwargs.get("env_name") or as_text(attrs.get("env"))
        else:
            env = as_text(attrs.get("env"))
            if not env:
                raise E2DataError(
                    f"{path}: no env_info or env_args attribute in 'data' (not a robosuite or robomimic demo file)"
                )
            kwargs, name, layout = {}, env, "robosuite"
        if not name:
            raise E2DataError(f"{path}: the file does not name its environment (env_info.env_name / env)")
        env_refused = None
        if not (env_args or env_info) or (version and version.split(".")[0] == "0"):
            written = f"written by robosuite {version}" if version else "no env_info attribute"
            env_refused = (
                f"a robosuite 0.x file ({written}, environment {name!r}): 0.x environments do not exist in "
                f"the installed robosuite {_installed()}"
            )
        kwargs.pop("env_name", None)
        return DemoFile(
            path=path,
            env_name=str(name),
            env_kwargs=kwargs,
            version=version,
            language=language,
            layout=layout,
            env_refused=env_refused,
        )


def _installed() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("robosuite")
    except PackageNotFoundError:
        return "(not installed)"


def model_xml(file: DemoFile, group, episode: str) -> tuple[str, str]:
    """The demo's model XML and where it came from ('inline' or 'models/<name>')."""
    value = as_text(group.attrs.get("model_file"))
    if not value:
        raise EpisodeError(episode, "model_file", "a model_file attribute (the scene's MJCF XML or its file name)")
    if "<mujoco" in value:
        return value, "inline"
    beside = file.path.parent / "models" / Path(value).name
    if not beside.is_file():
        raise EpisodeError(
            episode,
            "model_file",
            f"the model XML {value!r} in models/ beside the file (robosuite 1.0 layout): {beside} not found",
        )
    return beside.read_text(), f"models/{beside.name}"
