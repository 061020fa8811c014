"""`e2data convert robosuite`: what the command adds to converting (its options and help are declared in
``converters/robosuite_options.py``): a replay takes the files' demos (the shared ``--items`` selects them by
position, the scene's robot and task come from the file); ``--generate`` gives the generator its own options
and ``--count N --start A`` are the episodes ``A:A+N`` to generate (default 10 from 0)."""

from __future__ import annotations

from ..converters.robosuite_options import RobosuiteOptions
from . import convert


def run(options: RobosuiteOptions, common: convert.Common) -> None:
    from ..errors import E2DataError

    o = options
    if o.generate:  # --input is not the generator's (ignored)
        given = {k: v for k, v in o.converter_options().items() if k != "input"}
        count = 10 if o.count is None else o.count
        convert.run_common("robosuite", {**given, "episodes": f"{o.start}:{o.start + count}"}, common)
        return
    if not o.input:
        raise E2DataError("--input is required (a robosuite/robomimic demo.hdf5 or a folder of them), or --generate")
    if o.randomize_camera:
        raise E2DataError("--randomize-camera needs --generate (a replay shows the cameras the file's scene has)")
    if o.randomize_start:
        raise E2DataError("--randomize-start needs --generate (a replay starts where the file's demo starts)")
    if o.count is not None or o.start:
        raise E2DataError("--count/--start need --generate (a replay selects the files' demos with --items a:b)")
    replay = dict(input=o.input, cameras=o.cameras, size=o.size, instruction=o.instruction, robot_mask=o.robot_mask)
    convert.run_common("robosuite", replay, common)
