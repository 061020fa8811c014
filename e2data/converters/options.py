"""How a source declares itself, once: a :class:`Source` (its name, its converter, the pip extra with its
dependencies, the help and the example of its command) and one dataclass of options (an :class:`Options`)
whose fields carry their command-line spelling (:func:`option`).

Everything else is derived from that declaration: ``e2data convert <source>`` with its flags, defaults, help
and example (``commands/convert.py``), the registry that builds the converter by name
(``e2data.converters``), and the converter's own reading of its options (``Options.of``): a converter takes
keyword options named as the fields, gets them back as the dataclass, and keeps what changes its output in
``self.options`` (the run key).

This module and the ``<source>_options.py`` modules that use it import only the standard library and
``e2data``'s leaves, so ``e2data --help`` builds every convert command without numpy, tensorflow or a
simulator.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from ..errors import E2DataError

_SAME: Any = object()  # the command line's default is the option's own


@dataclass(frozen=True)
class Flag:
    """The command-line spelling of one option (the metadata ``option`` puts on a field)."""

    help: str
    flag: str | None = None  # '--name' [default: '--' + the field name in kebab case]
    short: str | None = None  # a one-letter alias, e.g. '-i'
    negatable: bool = False  # a bool spelled '--name/--no-name'
    parse: Callable[[Any], Any] | None = None  # the command line's text -> the option's value (the flag takes str)
    cli_default: Any = _SAME  # the default the command line shows and passes when it differs from the API's
    required: bool = False  # required on the command line (the API keeps its default and its own error)
    show_default: bool = True
    min: float | None = None
    max: float | None = None
    command_only: bool = False  # a switch of the command (e.g. rlds --inspect), never given to the converter
    cli: bool = True  # False: an API-only option, no flag

    def name(self, field: str) -> str:
        """The long flag of the option named ``field``."""
        return self.flag or "--" + field.replace("_", "-")

    def default(self, field: dataclasses.Field) -> Any:
        """The command line's default for ``field``: ``cli_default`` where given, else the field's own (a tuple
        of names as their comma-separated text); ``dataclasses.MISSING`` when there is none."""
        if self.cli_default is not _SAME:
            return self.cli_default
        if isinstance(field.default, tuple) and self.parse is not None:
            return ",".join(field.default)
        return field.default


def option(default: Any = dataclasses.MISSING, *, help: str = "", **spelling: Any) -> Any:
    """A field of an options dataclass: its API ``default`` (none: required) and its command-line spelling
    (the keyword arguments of :class:`Flag`). Mutable defaults are given as tuples."""
    return dataclasses.field(default=default, metadata={"cli": Flag(help=help, **spelling)})


def flag_of(field: dataclasses.Field) -> Flag:
    """The command-line spelling of ``field`` (a field declared without ``option`` is API-only)."""
    return field.metadata.get("cli") or Flag(help="", cli=False)


OptionsT = TypeVar("OptionsT", bound="Options")


class Options:
    """Base of a source's options dataclass (``@dataclass(frozen=True)`` subclasses declare the fields)."""

    @classmethod
    def of(cls: type[OptionsT], options: Mapping[str, Any], unknown: str | None = None) -> OptionsT:
        """The options a converter was given as keywords. Names that are not converter options are an
        ``E2DataError`` naming them (``unknown``: the source's label in that line, default the class name
        without ``Options``), never ignored: a misspelt or newer option must not convert without it; a
        missing required option is a ``TypeError`` (a programming error, as for any missing argument)."""
        names = {f.name for f in dataclasses.fields(cls) if not flag_of(f).command_only}
        extra = sorted(set(options) - names)
        if extra:
            label = unknown or cls.__name__.removesuffix("Options")
            raise E2DataError(f"unknown {label} converter options: {', '.join(extra)}")
        return cls(**{k: v for k, v in options.items() if k in names})

    @classmethod
    def from_command_line(cls: type[OptionsT], values: Mapping[str, Any]) -> OptionsT:
        """The options from the command line's values (by field name): each parsed by its flag's ``parse``."""
        parsed = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                parse = flag_of(f).parse
                parsed[f.name] = parse(values[f.name]) if parse else values[f.name]
        return cls(**parsed)

    def missing_input(self) -> str | None:
        """The one-line error for a local ``input`` that does not exist, in the same words for every source:
        ``--input PATH: no such file or folder (expected <the option's help>)``. None when it exists, is a URL
        (``<scheme>://``: the source's own library reads it), is not given, or the source has no ``input``.
        ``e2data convert`` asks before it builds the converter, so the answer costs no heavy import."""
        field = next((f for f in dataclasses.fields(self) if f.name == "input"), None)
        value = str(getattr(self, "input", "") or "")
        if field is None or not value or "://" in value or os.path.exists(os.path.expanduser(value)):
            return None
        what = flag_of(field).help.rstrip(".")
        first = what.split(" ", 1)[0]
        if len(first) == 1 or first[1:].islower():  # "A file", "Folder ..." -> "a file", "folder ..."; "DROID" stays
            what = what[0].lower() + what[1:]
        return f"--input {value}: no such file or folder (expected {what})"

    def converter_options(self) -> dict[str, Any]:
        """The keyword options of the converter (what ``make_converter`` takes): every field but the
        command's own switches."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if not flag_of(f).command_only}


@dataclass(frozen=True)
class Source:
    """One source: ``e2data.converters`` lists them, ``e2data convert <name>`` is generated from them.

    ``converter`` is ``'module:attribute'``, a ``Converter`` class or a factory taking the keyword options
    (imported on first use, so the source's dependencies load only then). ``options`` is the options dataclass;
    None for a source with no convert command of its own (the store source that ``curate`` uses). ``extra`` is
    the pip extra that installs the converter's dependencies ('' for the core install); ``help`` is the
    command's help (first line: its summary in ``e2data convert --help``), ``example`` its example line."""

    name: str
    converter: str
    options: type[Options] | None = None
    extra: str = ""
    help: str = ""
    example: str = ""

    def factory(self) -> tuple[str, str]:
        """(module, attribute) of the converter."""
        module, _, attribute = self.converter.partition(":")
        return module, attribute
