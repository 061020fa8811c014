"""`e2data convert rlds`: what the command adds to converting (its options and help are declared in
``converters/rlds_options.py``): ``--inspect`` prints the dataset's features and a spec skeleton instead, and
a conversion needs ``--spec``."""

from __future__ import annotations

import typer

from ..converters.rlds_options import RldsOptions
from . import convert


def run(options: RldsOptions, common: convert.Common) -> None:
    from ..errors import E2DataError

    if options.inspect:
        inspect(options.input, options.split)
        return
    if not options.spec:
        raise E2DataError(
            "--spec: expected an RLDS spec (bridge, fractal, berkeley_autolab_ur5 or a YAML file); "
            "--inspect prints a skeleton for this dataset"
        )
    convert.run_common("rlds", options.converter_options(), common)


def inspect(input: str, split: str) -> None:
    """Print the features of the RLDS dataset at ``input`` (path, kind, dtype, shape, encoding, description)
    and a spec skeleton for it, as plain text on stdout (to paste into a YAML file)."""
    from ..converters.rlds_inspect import feature_rows, spec_skeleton
    from ..converters.rlds_reader import RldsDataset

    dataset = RldsDataset(input, split)
    lines = [
        f"# {dataset.dataset_dir}: {dataset.identity()}",
        "# features: path, kind, dtype, shape, encoding, description",
    ]
    for row in feature_rows(dataset):
        desc = f"  {row['description'][:70]}" if row["description"] else ""
        lines.append(
            f"#   {row['path']:50s} {row['kind']:7s} {row['dtype']:8s} {str(row['shape']):14s} "
            f"{row['encoding']:5s}{desc}".rstrip()
        )
    typer.echo("\n".join(lines) + "\n" + spec_skeleton(dataset), nl=False)
