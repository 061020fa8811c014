"""ManiSkill sources: ManiSkill3 ``RecordEpisode`` trajectories (``X.h5`` + ``X.json``, module ``maniskill_h5``) and
the Open-X RLDS form ``maniskill_dataset_converted_externally_to_rlds`` (module ``maniskill_rlds``, read with
tensorflow-datasets). Their shared conventions and options are in ``maniskill_conventions``.

``maniskill_converter`` picks the form from ``--input``: a folder holding a prepared TFDS dataset
(``dataset_info.json`` in it, in a version folder below it, or in ``<data_dir>/<dataset>/<version>``) is the RLDS
form; anything else is read as trajectories. TensorFlow is imported only for the RLDS form.
"""

from __future__ import annotations

from pathlib import Path

from .maniskill_conventions import ManiskillBase


def _holds_tfds_dataset(path: Path) -> bool:
    return path.is_dir() and any(
        any(path.glob(pattern)) for pattern in ("dataset_info.json", "*/dataset_info.json", "*/*/dataset_info.json")
    )


def maniskill_converter(input: str = "", **options) -> ManiskillBase:
    """The ManiSkill converter for ``input``'s form (options: see ``ManiskillBase``)."""
    if input and _holds_tfds_dataset(Path(input)):
        from .maniskill_rlds import ManiskillRldsConverter

        return ManiskillRldsConverter(input=input, **options)
    from .maniskill_h5 import ManiskillH5Converter

    return ManiskillH5Converter(input=input, **options)
