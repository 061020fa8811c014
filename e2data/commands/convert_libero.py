"""`e2data convert libero`: what the command adds to converting (its options and help are declared in
``converters/libero_options.py``): ``--no-sim`` is ``--mode direct``, and ``--input`` is checked first."""

from __future__ import annotations

from ..converters.libero_options import LiberoOptions
from . import convert


def run(options: LiberoOptions, common: convert.Common) -> None:
    from ..errors import E2DataError

    mode = options.mode
    if options.no_sim:
        if mode not in ("sim", "direct"):
            raise E2DataError(f"--mode {mode!r}: expected sim or direct")
        mode = "direct"
    if not options.input:
        raise E2DataError("--input is required: a LIBERO *_demo.hdf5 file or a folder of them")
    # Demos that fail or drift on replay are dropped by the converter (reported with the reason).
    convert.run_common("libero", {**options.converter_options(), "mode": mode}, common)
