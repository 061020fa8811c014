"""Collating a batch into one buffer, so that a DataLoader worker hands the main process one tensor, not 15.

``collate(samples)`` gives what torch's ``default_collate`` gives for the loader's samples (the same keys in
the same order; every array, numpy scalar and number stacked into a tensor of the same dtype and shape;
strings as lists), but every tensor of the batch is a view of one uint8 buffer. In a worker that buffer is
one shared-memory segment and the batch is sent as ``_Packed``, which unpickles in the main process to the
plain dict of views.

Why: torch passes each tensor of a batch through its own shared-memory segment whose file descriptor the
main process fetches over a new authenticated connection to the worker (``multiprocessing.resource_sharer``),
a cost per tensor in both processes, on the cores that build the samples; one segment per batch pays it once
(``benchmarks/bench_loader.py`` measures the difference).
"""

from __future__ import annotations

import numpy as np
import torch

_ALIGN = 64  # every field starts at a multiple of this (any dtype may be viewed there)


class _Packed:
    """A batch in transit from a worker: the buffer, each field's (key, torch dtype, shape, byte offset) and
    the fields that are not packed (strings, other objects). Unpickles to the dict (``_unpack``)."""

    def __init__(self, buffer: torch.Tensor, fields: list, others: dict, order: list):
        self.buffer, self.fields, self.others, self.order = buffer, fields, others, order

    def __reduce__(self):
        return _unpack, (self.buffer, self.fields, self.others, self.order)


def _unpack(buffer: torch.Tensor, fields: list, others: dict, order: list) -> dict:
    """The batch as a dict in ``order``: packed fields as views of ``buffer``, the others as they are."""
    out = dict(others)
    for key, dtype, shape, offset, nbytes in fields:
        out[key] = buffer[offset : offset + nbytes].view(dtype).view(shape)
    return {key: out[key] for key in order}


def _packable(value) -> np.ndarray | None:
    """``value`` as an array when ``default_collate`` would make it a tensor of the same dtype (numpy arrays
    and scalars of numbers and bools, Python ints and floats), else None."""
    if isinstance(value, (np.ndarray, np.generic)) and value.dtype.kind in "biuf":
        return np.asarray(value)
    if isinstance(value, bool):
        return np.asarray(value, dtype=np.bool_)
    if isinstance(value, int):
        return np.asarray(value, dtype=np.int64)
    if isinstance(value, float):
        return np.asarray(value, dtype=np.float64)
    return None


def collate(samples: list[dict]) -> dict:
    """The batch of ``samples`` (dicts with the same keys): ``default_collate``'s result, every tensor a view
    of one buffer (module docstring); in a DataLoader worker a ``_Packed`` that arrives as that dict."""
    from torch.utils.data import default_collate, get_worker_info

    first, n = samples[0], len(samples)
    fields, others, columns, offset = [], {}, [], 0
    for key, value in first.items():
        array = _packable(value)
        if isinstance(value, str):
            others[key] = [s[key] for s in samples]
        elif array is None:
            others[key] = default_collate([s[key] for s in samples])
        else:
            shape = (n,) + array.shape
            nbytes = int(np.prod(shape, dtype=np.int64)) * array.dtype.itemsize
            fields.append((key, torch.from_numpy(array.reshape(-1)[:0]).dtype, shape, offset, nbytes))
            columns.append(array.dtype)
            offset += -(-nbytes // _ALIGN) * _ALIGN
    in_worker = get_worker_info() is not None
    if in_worker:  # one shared-memory segment, written in place (as default_collate does per tensor)
        buffer = torch.empty(0, dtype=torch.uint8).set_(torch.UntypedStorage._new_shared(max(offset, 1)))
    else:
        buffer = torch.empty(max(offset, 1), dtype=torch.uint8)
    raw = buffer.numpy()
    for (key, _, shape, start, nbytes), dtype in zip(fields, columns):
        np.stack([s[key] for s in samples], out=raw[start : start + nbytes].view(dtype).reshape(shape))
    order = list(first)
    if in_worker:
        return _Packed(buffer, fields, others, order)
    return _unpack(buffer, fields, others, order)
