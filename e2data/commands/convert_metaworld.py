"""`e2data convert metaworld`: what the command adds to converting (its options and help are declared in
``converters/metaworld_options.py``): ``--count N --start A`` are the converter's episodes ``A:A+N`` of each
task."""

from __future__ import annotations

from ..converters.metaworld_options import MetaworldOptions
from . import convert


def run(options: MetaworldOptions, common: convert.Common) -> None:
    episodes = f"{options.start}:{options.start + options.count}"
    convert.run_common("metaworld", {**options.converter_options(), "episodes": episodes}, common)
