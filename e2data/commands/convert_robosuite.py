"""`e2data convert robosuite`: what the command adds to converting (its options and help are declared in
``converters/robosuite_options.py``): a replay takes the files' demos (``--episodes`` selects them by position,
the scene's robot and task come from the file); ``--generate`` gives the generator its own options and
``--episodes`` is the episodes to generate (default 10)."""

from __future__ import annotations

from ..converters.robosuite_options import RobosuiteOptions
from . import convert


def run(options: RobosuiteOptions, common: convert.Common) -> None:
    from ..errors import E2DataError

    o = options
    if o.generate:  # --input is not the generator's (ignored)
        given = {k: v for k, v in o.converter_options().items() if k != "input"}
        convert.run_common("robosuite", {**given, "episodes": o.episodes or "10"}, common)
        return
    if not o.input:
        raise E2DataError("--input is required (a robosuite/robomimic demo.hdf5 or a folder of them), or --generate")
    if o.randomize_camera:
        raise E2DataError("--randomize-camera needs --generate (a replay shows the cameras the file's scene has)")
    common.episodes = o.episodes
    replay = dict(input=o.input, cameras=o.cameras, size=o.size, instruction=o.instruction)
    convert.run_common("robosuite", replay, common)
