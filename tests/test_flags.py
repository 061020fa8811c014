"""One meaning per flag name (issue #27): every flag of every command, collected from the Typer app, is checked
against the one table of meanings (``e2data/commands/flags.py``); the spellings that used to mean something else
are refused with a one-line hint and exit status 2; defaults agree between the commands that share a flag
(unless the table says why not); docs/cli.md is that table. The checker itself is run on a command that reuses a
name for something else, so it is shown to fail."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from e2data.cli import app
from e2data.commands import flags

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def commands(typer_app) -> dict[str, list]:
    """Every leaf command of ``typer_app`` ('convert metaworld', 'info', ...) -> its click options."""
    out = {}

    def walk(cmd, path):
        if hasattr(cmd, "commands"):
            for name, sub in cmd.commands.items():
                walk(sub, (*path, name))
        else:
            out[" ".join(path)] = [p for p in cmd.params if p.param_type_name == "option" and p.opts[0] != "--help"]

    walk(typer.main.get_command(typer_app), ())
    return out


def _long(p) -> str:
    return next(o for o in p.opts if o.startswith("--"))


def _kind(p) -> str:
    """The value's type: 'int', 'str', 'bool'... (optional and repeated values as their element's)."""
    kind = p.bare_type().replace(" | None", "").replace("None | ", "")
    return kind.removeprefix("list[").removesuffix("]")


def _default(p):
    return None if p.default in ("", None) else p.default


def problems(cmds: dict[str, list], meanings=None) -> list[str]:
    """What is wrong with the flags of ``cmds`` against ``meanings`` (default: ``flags.MEANINGS``), one line each."""
    meanings = flags.MEANINGS if meanings is None else meanings
    found, by_flag = [], {}
    for command, params in cmds.items():
        for p in params:
            if p.hidden:
                if flags.retired(command, p.opts[0]) is None:
                    found.append(f"{command} {p.opts[0]}: hidden, but not a retired spelling of flags.RETIRED")
                continue
            flag = _long(p)
            by_flag.setdefault(flag, []).append((command, p))
            m = meanings.get(flag)
            if m is None:
                found.append(f"{command} {flag}: no meaning declared in flags.MEANINGS")
            elif not m.takes(command):
                found.append(
                    f"{command} {flag}: {flag} means {m.text!r} (in {', '.join(m.commands)}); "
                    "list the command there if it means that, else use another name"
                )
            else:
                shorts = [o for o in p.opts if not o.startswith("--")]
                if shorts != ([m.short] if m.short else []):
                    found.append(f"{command} {flag}: short alias {shorts}, the table says {m.short or 'none'}")
    for flag, m in meanings.items():
        taking = {c for c, _ in by_flag.get(flag, [])}
        for pattern in m.commands:
            matched = {c for c in cmds if flags.Meaning(flag, "", (pattern,)).takes(c)}
            if not matched or not matched <= taking:
                found.append(
                    f"{flag}: {pattern!r} names commands without {flag}: {sorted(matched - taking) or pattern}"
                )
    for flag, uses in by_flag.items():
        kinds = {_kind(p) for _, p in uses}
        if len(kinds) > 1:
            found.append(f"{flag}: values of several kinds {sorted(kinds)} in {[c for c, _ in uses]}")
        defaults = {repr(_default(p)) for _, p in uses}
        m = meanings.get(flag)
        if len(defaults) > 1 and m is not None and not m.defaults:
            found.append(f"{flag}: defaults {sorted(defaults)} differ between {[c for c, _ in uses]} (say why)")
    shorts = {}
    for m in meanings.values():
        if m.short:
            shorts.setdefault(m.short, []).append(m.flag)
    found += [f"{s}: short alias of {fs}" for s, fs in shorts.items() if len(fs) > 1]
    return found


def test_every_flag_of_every_command_has_its_one_meaning():
    assert not problems(commands(app)), "\n".join(problems(commands(app)))


def test_a_command_that_reuses_a_name_for_something_else_fails_the_check():
    """The clash the issue found, rebuilt: a new command whose --episodes is a count."""
    extra = typer.Typer()

    @extra.command("newsim")
    def newsim(
        episodes: int = typer.Option(20, "--episodes", help="Closed-loop episodes."),
        split: bool = typer.Option(False, "--split", help="Split the store."),
    ):
        pass

    @extra.command("info")
    def info(store: str = typer.Option(None, "--store", "-x", help="A store.")):
        pass

    cmds = {"eval newsim" if c == "newsim" else c: params for c, params in commands(extra).items()}
    found = problems(cmds)
    assert any(line.startswith("eval newsim --episodes: --episodes means 'Store episodes") for line in found), found
    assert any(line.startswith("eval newsim --split: --split means") for line in found), found
    assert "info --store: short alias ['-x'], the table says -s" in found, found
    # a flag shared with the real commands but of another kind or default is caught too
    both = {**commands(app), **cmds}
    meanings = {
        **flags.MEANINGS,
        "--episodes": flags.Meaning("--episodes", "x", (*flags.MEANINGS["--episodes"].commands, "eval newsim")),
    }
    found = problems(both, meanings)
    assert any(line.startswith("--episodes: values of several kinds") for line in found), found
    assert any(line.startswith("--episodes: defaults") for line in found), found


def _retired_uses() -> list[tuple[str, str]]:
    return sorted((c, p.opts[0]) for c, params in commands(app).items() for p in params if p.hidden)


def test_every_retired_spelling_is_a_hidden_option_where_it_is_declared():
    uses = _retired_uses()
    for r in flags.RETIRED:
        for pattern in r.commands:
            matched = [c for c in commands(app) if flags.Meaning(r.flag, "", (pattern,)).takes(c)]
            assert matched and all((c, r.flag) in uses for c in matched), (r.flag, pattern)
    assert {("convert metaworld", "--episodes"), ("convert rlds", "--split"), ("eval metaworld", "--episodes")} <= set(
        uses
    )


@pytest.mark.parametrize("command,flag", _retired_uses(), ids=lambda x: x)
def test_retired_spellings_are_refused_with_one_line_and_exit_2(command, flag):
    res = runner.invoke(app, [*command.split(), flag, "3"])
    assert res.exit_code == 2, res.output
    assert res.output == f"error: {flags.retired(command, flag).hint('3')}\n", res.output
    assert "Traceback" not in res.output and res.exception is None or isinstance(res.exception, SystemExit)


@pytest.mark.parametrize(
    "argv,line",
    [
        (
            ["convert", "metaworld", "--episodes", "3"],
            "--episodes now names store episodes; use --count 3 for how many to generate per task",
        ),
        (["convert", "metaworld", "--episodes", "5:10"], "use --start 5 --count 5 for how many to generate per task"),
        (["convert", "rlds", "--input", "x", "--episodes", "0:100"], "use --items 0:100 for input items by position"),
        (["convert", "droid", "--split", "val"], "use --tfds-split val for the TFDS split"),
        (["eval", "metaworld", "--episodes", "20"], "use --count 20 for how many to evaluate"),  # before --checkpoint
        (["calibrate", "run", "--episode", "12", "--wrist", "w"], "use --episodes 12"),
        (["train", "--workers", "2"], "use --loader-workers 2"),
        (["convert", "maniskill", "--fps", "30"], "use --control-freq 30"),
    ],
)
def test_the_old_spellings_say_what_to_write_instead(argv, line):
    res = runner.invoke(app, argv)
    assert res.exit_code == 2 and line in res.output and res.output.count("\n") == 1, res.output


def test_defaults_agree_between_commands():
    """`export --action-space` is train's (and stats') default: ours."""
    cmds = commands(app)
    default = {c: p.default for c, ps in cmds.items() for p in ps if p.opts[0] == "--action-space"}
    assert default == {"export lerobot": "ours", "stats": "ours", "train": "ours"}


def test_docs_cli_md_is_the_table():
    page = (ROOT / "docs/cli.md").read_text()
    assert page == flags.markdown(), "docs/cli.md is out of date: python -m e2data.commands.flags > docs/cli.md"
    table = page.split("## Every flag")[1].split("\n## ")[0]
    for flag in flags.MEANINGS:
        assert table.count(f"| `{flag}`") == 1, flag  # every flag once


# ------------------------------------------------------------------ the new spellings do what they say


def test_count_and_start_generate_those_metaworld_episodes(tmp_path):
    import e2data

    out = tmp_path / "mw.zarr"
    args = ["convert", "metaworld", "--tasks", "reach-v3", "--cameras", "corner", "--size", "16", "--max-steps", "4"]
    res = runner.invoke(app, [*args, "--start", "1", "--count", "2", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert [e.source_id for e in e2data.open_store(out)] == ["reach-v3/00001", "reach-v3/00002"]
    res = runner.invoke(app, [*args, "--count", "3", "--out", str(out)])  # 0:3: only episode 0 is new
    assert res.exit_code == 0 and "1 episodes written" in " ".join(res.output.split()), res.output
    res = runner.invoke(app, [*args, "--items", "1:2", "--count", "3", "--out", str(tmp_path / "one.zarr")])
    assert res.exit_code == 0, res.output  # --items selects among the generated items, by position
    assert [e.source_id for e in e2data.open_store(tmp_path / "one.zarr")] == ["reach-v3/00001"]


def test_a_replay_refuses_count(tmp_path):
    demo = next((ROOT / "tests/data/robosuite").rglob("*.hdf5"))
    res = runner.invoke(app, ["convert", "robosuite", "--input", str(demo), "--count", "3", "--out", str(tmp_path)])
    assert res.exit_code == 1 and "--count/--start need --generate" in res.output and "--items" in res.output


def test_control_freq_sets_a_maniskill_recordings_rate(tmp_path):
    import maniskill_fixtures

    import e2data

    path = tmp_path / "PickCube-v1" / "trajectory.h5"
    maniskill_fixtures.write_h5(path, episodes=1, T=4)
    out = tmp_path / "ms.zarr"
    res = runner.invoke(app, ["convert", "maniskill", "--input", str(path), "--control-freq", "40", "--out", str(out)])
    assert res.exit_code == 0, res.output
    np.testing.assert_allclose(np.diff(e2data.open_store(out).episode(0).timestamps), 1 / 40)


def test_tfds_split_names_the_split_it_reads(tmp_path):
    bridge = ROOT / "tests/data/bridge_dataset/1.0.0"
    res = runner.invoke(app, ["convert", "rlds", "--input", str(bridge), "--inspect", "--tfds-split", "nope"])
    assert res.exit_code == 1 and "--tfds-split 'nope': the dataset has splits" in res.output, res.output
