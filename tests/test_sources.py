"""One declaration per source: the registry, the `e2data convert` commands, the pyproject extras and the
docs/sources pages agree, and docs/architecture.md's recipe for a new source is all a new source needs."""

from __future__ import annotations

import dataclasses
import importlib
import re
import sys
import textwrap
from pathlib import Path

import pytest
import typer.main
from typer.testing import CliRunner

import e2data
from e2data import cli, converters
from e2data.converters.options import Source, flag_of
from e2data.errors import E2DataError

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()

# Extras that `all` leaves out on purpose, and why (README and docs/sources/<source>.md say how to install them).
NOT_IN_ALL = {"libero": "the LIBERO scene assets (~700 MB); `make install-dev` installs .[all,libero]"}


def commands() -> dict:
    return typer.main.get_command(cli.build_app()).commands["convert"].commands


def extras() -> dict[str, list[str]]:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]


def user_facing() -> dict[str, Source]:
    return {name: s for name, s in converters.sources().items() if s.options is not None}


def test_every_source_has_a_command_and_every_command_a_source():
    assert list(commands()) == list(user_facing())  # same names, in the declared order
    assert set(converters.REGISTRY) == set(converters.sources())
    assert set(user_facing()) == {"metaworld", "droid", "maniskill", "libero", "robosuite", "custom", "rlds", "lerobot"}


def test_each_command_is_its_declaration():
    """Flags, short aliases, defaults, help and example of `convert <source>` come from its Source."""
    cmds = commands()
    for name, source in user_facing().items():
        cmd = cmds[name]
        assert cmd.epilog == f"Example: {source.example}" and source.example.startswith(f"e2data convert {name} ")
        # the first paragraph (the CLI reflows a docstring's lines to the terminal's width)
        assert " ".join(cmd.help.split("\n\n")[0].split()) == " ".join(source.help.split("\n\n")[0].split())
        params = {p.name: p for p in cmd.params}
        for f in dataclasses.fields(source.options):
            flag = flag_of(f)
            if not flag.cli:
                assert f.name not in params
                continue
            p = params[f.name]
            long_flag = flag.name(f.name)
            assert p.opts[0] == long_flag and re.fullmatch(r"--[a-z0-9]+(-[a-z0-9]+)*", long_flag), (name, f.name)
            assert (flag.short in p.opts) if flag.short else len(p.opts) == 1
            assert p.secondary_opts == ([f"--no-{long_flag[2:]}"] if flag.negatable else [])
            assert p.help == flag.help and flag.help, (name, f.name)
            required = flag.required or f.default is dataclasses.MISSING
            assert p.required == required
            if not required:
                assert p.default == flag.default(f), (name, f.name)


def test_commands_that_do_more_than_convert_belong_to_a_source():
    """commands/convert_<source>.py (rlds --inspect, robosuite's two modes, libero --no-sim, metaworld's
    --count/--start) name a source and define ``run(options, common)``."""
    modules = sorted(p.stem.removeprefix("convert_") for p in (ROOT / "e2data/commands").glob("convert_*.py"))
    assert modules == ["libero", "metaworld", "rlds", "robosuite"]
    for name in modules:
        assert name in user_facing()
        assert callable(importlib.import_module(f"e2data.commands.convert_{name}").run)


def test_each_extra_exists_and_all_installs_it():
    known, everything = extras(), extras()["all"][0]
    in_all = set(re.fullmatch(r"e2data\[(.*)\]", everything).group(1).split(","))
    for name, source in converters.sources().items():
        if not source.extra:  # the core install (the store source)
            assert name == "store"
            continue
        assert source.extra in known, f"{name}: extra {source.extra!r} is not in pyproject.toml"
        assert source.extra in in_all or source.extra in NOT_IN_ALL, f"`all` does not install {source.extra!r}"
    assert set(NOT_IN_ALL) <= set(known) and not set(NOT_IN_ALL) & in_all


def test_each_source_has_its_docs_page():
    pages = {p.stem for p in (ROOT / "docs/sources").glob("*.md")}
    assert pages == set(user_facing()), "one docs/sources/<source>.md per source with a convert command"
    for name, source in user_facing().items():
        assert source.converter.startswith(f"e2data.converters.{name}") or name == "maniskill"


def test_unknown_options_are_named_where_a_converter_refuses_them():
    from e2data.converters.droid_options import DroidOptions
    from e2data.converters.rlds_options import RldsOptions

    for name in set(converters.sources()) - {"store"}:  # a misspelt option is refused, never converted without
        with pytest.raises(E2DataError, match=r"^unknown \S+ converter options: robot_masks$"):
            converters.make_converter(name, robot_masks=True)

    with pytest.raises(E2DataError, match=r"^unknown DROID converter options: nope, zzz$"):
        DroidOptions.of({"input": "x", "zzz": 1, "nope": 2}, unknown="DROID")
    with pytest.raises(E2DataError, match="unknown RLDS converter options: inspect"):  # the command's switch
        RldsOptions.of({"input": "x", "spec": "bridge", "inspect": True}, unknown="RLDS")
    assert RldsOptions.of({"input": "x", "spec": "bridge"}).converter_options() == {
        "input": "x",
        "spec": "bridge",
        "split": "train",
    }


# --------------------------------------------------------------------------- the recipe, followed
TINY_CONVERTER = '''
"""A tiny source: one episode per <name>.npz in --input (array "xyz": (T, 3) end-effector positions, metres)."""

from pathlib import Path

import numpy as np

from e2data import geometry
from e2data.converters.base import Converter, Item
from e2data.episode import Camera, Episode

from .tiny_options import TinyOptions


class TinyConverter(Converter):
    name = "tiny"

    def __init__(self, **options):
        o = TinyOptions.of(options, unknown="tiny")
        self.files = sorted(Path(o.input).glob("*.npz"))
        super().__init__(input=str(o.input), cameras=list(o.cameras), size=o.size, grasp=o.grasp)

    def items(self):
        return [Item(key=p.stem, ordinal=i, payload=p) for i, p in enumerate(self.files)]

    def convert(self, item):
        xyz = np.load(item.payload)["xyz"]
        T, size = len(xyz), self.options["size"]
        ee = geometry.make_pose(np.broadcast_to(np.diag([1.0, -1.0, -1.0]), (T, 3, 3)), xyz)
        rgb = np.full((T, size, size, 3), 7 * item.ordinal, np.uint8)
        K = geometry.K_from_fovy(60, size, size)
        view = geometry.make_pose(np.diag([1.0, -1.0, -1.0]), [0.5, 0.0, 1.0])
        cameras = {c: Camera(K=K, T_base_cam=view, rgb=rgb) for c in self.options["cameras"]}
        gripper = np.linspace(1, 0, T) if self.options["grasp"] else np.ones(T)
        return Episode(
            source="tiny", source_id=item.key, ee_pose=ee, gripper=gripper, timestamps=np.arange(T) * 0.1,
            cameras=cameras, language=["move"], task="move", robot="tiny-arm", success=True,
        )
'''

TINY_OPTIONS = '''
from dataclasses import dataclass

from e2data.converters.options import Options, Source, option
from e2data.selection import split_list


@dataclass(frozen=True)
class TinyOptions(Options):
    input: str = option(short="-i", help="Folder of <name>.npz episodes.")
    cameras: tuple = option(("front",), parse=split_list, help="Comma-separated camera names.")
    size: int = option(16, min=8, max=64, help="Frame size in pixels (square).")
    grasp: bool = option(True, negatable=True, help="Close the gripper over the episode.")


SOURCE = Source(
    "tiny",
    converter="tinysrc.tiny:TinyConverter",
    options=TinyOptions,
    help="""Convert tiny recordings.

    One episode per .npz file.
    """,
    example="e2data convert tiny --input recordings/ --out store.zarr",
)
'''


@pytest.fixture
def tiny_source(tmp_path, monkeypatch):
    """The recipe's edits for a source `tiny`: its converter module, its declaration module, and its line in
    ``e2data.converters.SOURCE_MODULES`` (here in a package of its own on the path)."""
    package = tmp_path / "pkg" / "tinysrc"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "tiny.py").write_text(textwrap.dedent(TINY_CONVERTER))
    (package / "tiny_options.py").write_text(textwrap.dedent(TINY_OPTIONS))
    monkeypatch.syspath_prepend(str(tmp_path / "pkg"))
    monkeypatch.setattr(converters, "SOURCE_MODULES", [*converters.SOURCE_MODULES, "tinysrc.tiny_options"])
    yield
    for name in [m for m in sys.modules if m.startswith("tinysrc")]:
        del sys.modules[name]


def test_a_new_source_is_its_converter_and_its_declaration(tiny_source, tmp_path):
    import numpy as np

    data = tmp_path / "recordings"
    data.mkdir()
    for i, T in enumerate((5, 8)):
        np.savez(
            data / f"take{i}.npz", xyz=np.stack([np.full(T, 0.4), np.linspace(0, 0.1 * (i + 1), T), np.full(T, 0.2)], 1)
        )
    app = cli.build_app()

    res = runner.invoke(app, ["convert", "--help"])
    assert res.exit_code == 0 and "tiny" in res.output and "Convert tiny recordings." in res.output
    res = runner.invoke(app, ["convert", "tiny", "--help"], env={"COLUMNS": "200"})
    text = " ".join(res.output.split())
    assert res.exit_code == 0 and "Example: e2data convert tiny --input recordings/ --out store.zarr" in text
    assert "--grasp --no-grasp" in text and "--shard" in text and "[default: front]" in text

    store = tmp_path / "tiny.zarr"
    args = ["convert", "tiny", "-i", str(data), "--cameras", "front, side", "--size", "12", "--no-grasp"]
    res = runner.invoke(app, [*args, "--out", str(store)])
    assert res.exit_code == 0, res.output
    assert "2 episodes written" in " ".join(res.output.split())
    s = e2data.open_store(store)
    assert [e.source_id for e in s] == ["take0", "take1"] and [len(e) for e in s] == [5, 8]
    ep = s.episode(1)
    assert set(ep.cameras) == {"front", "side"} and ep.cameras["side"].frame(3).shape == (12, 12, 3)
    np.testing.assert_allclose(ep.ee_pose[-1][:3, 3], [0.4, 0.2, 0.2])
    np.testing.assert_array_equal(ep.gripper, np.ones(8))  # --no-grasp reached the converter
    res = runner.invoke(app, [*args, "--out", str(store)])  # the run key comes from the declared options: resumes
    assert res.exit_code == 0 and "2 already in the store" in " ".join(res.output.split())

    res = runner.invoke(app, ["convert", "tiny", "-i", str(data), "--size", "100", "--out", str(tmp_path / "x.zarr")])
    assert res.exit_code == 2 and "Invalid value for '--size'" in res.output
    with pytest.raises(E2DataError, match="unknown tiny converter options: colour"):
        converters.make_converter("tiny", input=str(data), colour="red")
    with pytest.raises(E2DataError, match="expected one of: custom, .*tiny"):
        converters.make_converter("tinyy")


def test_convert_builds_only_its_commands_from_light_declarations():
    """`e2data convert ...` in a new process registers the convert sub-app alone, and the declarations it is
    generated from import neither numpy nor any converter module."""
    import json
    import subprocess

    code = (
        "import sys, json\n"
        "sys.argv = ['e2data', 'convert', 'droid', '--help']\n"
        "from e2data import cli\n"
        "try:\n    cli.main()\nexcept SystemExit as exc:\n    assert not exc.code, exc.code\n"
        "loaded = [m for m in sys.modules if m.split('.')[0] == 'numpy' or m.startswith('e2data.commands.')\n"
        "          or (m.startswith('e2data.converters.') and not m.endswith('options'))]\n"
        "print('LOADED', json.dumps(sorted(loaded)))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    help_text, loaded = res.stdout.rsplit("LOADED", 1)
    assert "Example: e2data convert droid" in help_text
    assert json.loads(loaded) == ["e2data.commands.common", "e2data.commands.convert", "e2data.commands.flags"]
