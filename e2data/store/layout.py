"""Opening, creating and recognising e2data stores on disk (zarr v3 local directories or fsspec URLs).

Opening a store for reading needs only its metadata documents (the ``zarr.json`` files of the root, of
``segments`` and of every segment), so they are read as raw JSON without zarr: :class:`LocalDocuments` with
plain file reads, ``remote.RemoteRoot`` with one batch of concurrent GETs. zarr itself (a slow import) is
loaded only when arrays are read or written.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .._version import __version__
from ..errors import E2DataError
from ..schemas import CURRENT
from .remote import is_url

if TYPE_CHECKING:
    import zarr

ROOT_ATTR = "e2data"
OLDER = ("e2data/v1", "e2data/v2")  # schemas this version no longer reads (see the schema's "changes")


def _json_default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.integer, np.floating, np.bool_)):
        return o.item()
    return str(o)


def jsonable(obj):
    """``obj`` as plain JSON types (numpy arrays and scalars converted, anything else as str), for attributes."""
    return json.loads(json.dumps(obj, default=_json_default))


SEGMENTS = "segments"


def write_attributes(group: zarr.Group, attributes: dict) -> None:
    """Replace ``group``'s attributes with one write of its ``zarr.json`` (an atomic and durable replace on local
    disks: ``durable.commit``; one PUT on object stores), as compact JSON: zarr's own attribute update indents
    the file, which puts every value of a segment's record table on a line of its own."""
    from zarr.core.buffer import default_buffer_prototype
    from zarr.core.sync import sync

    from .durable import commit, local_dir

    meta = {**group.metadata.to_dict(), "attributes": attributes}
    body = json.dumps(meta, allow_nan=False, separators=(",", ":")).encode()
    folder = local_dir(group)
    if folder is not None:
        commit(os.path.join(folder, "zarr.json"), body)
        return
    key = f"{group.path}/zarr.json" if group.path else "zarr.json"
    sync(group.store.set(key, default_buffer_prototype().buffer.from_bytes(body)))


def _options(path) -> dict | None:
    """fsspec options for object stores (store/remote.py), None for local paths."""
    if not is_url(path):
        return None
    from .remote import storage_options

    return storage_options(str(path)) or None


def is_store(path: str | os.PathLike) -> bool:
    if is_url(path):  # object stores: store/remote.py
        from .remote import store_state

        return store_state(str(path)) == "store"
    p = Path(path)
    meta = p / "zarr.json"
    if not meta.is_file():
        return False
    try:
        return ROOT_ATTR in json.loads(meta.read_text()).get("attributes", {})
    except (OSError, ValueError):
        return False


def _is_bare_group(path: Path) -> bool:
    """A store that another process is creating right now: a zarr group without attributes that holds
    nothing but (possibly) the empty 'segments' group. A foreign zarr group with data is not one."""
    try:
        meta = json.loads((path / "zarr.json").read_text())
    except (OSError, ValueError):
        return False
    if meta.get("node_type") != "group" or meta.get("attributes"):
        return False
    children = {p.name for p in path.iterdir()} - {"zarr.json"}
    return children <= {SEGMENTS} and (not children or not any(p.is_dir() for p in (path / SEGMENTS).iterdir()))


class LocalDocuments:
    """The metadata documents of a store on a local disk, read with plain file reads (no zarr). The remote
    counterpart with the same two methods is ``remote.RemoteRoot``."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def get(self, keys: list[str]) -> list[bytes | None]:
        """The bytes of each key (a path below the root), None where there is no such file."""
        out = []
        for key in keys:
            try:
                with open(self.root / key, "rb") as f:
                    out.append(f.read())
            except (FileNotFoundError, NotADirectoryError):
                out.append(None)
            except OSError as exc:
                raise E2DataError(f"damaged store: cannot read {self.root / key}: {exc.strerror}") from None
        return out

    def list_dir(self, prefix: str) -> list[str]:
        """Names of the entries directly below ``prefix`` ([] where it does not exist)."""
        try:
            return os.listdir(self.root / prefix)
        except (FileNotFoundError, NotADirectoryError):
            return []


def documents_of(group):
    """The metadata documents below an opened zarr group (its local directory or its fsspec path);
    ``group`` itself where it is already documents (``LocalDocuments``, ``remote.RemoteRoot``)."""
    store = getattr(group, "store", None)
    if store is None:
        return group
    fs = getattr(store, "fs", None)  # zarr's FsspecStore
    if fs is not None:
        from .remote import RemoteRoot

        # zarr's file system runs on zarr's event loop: the same URL with e2data's own file system instead
        return RemoteRoot(fs.unstrip_protocol(f"{store.path.rstrip('/')}/{group.path}".rstrip("/")))
    return LocalDocuments(Path(store.root) / group.path)


def root_attributes(path: str | os.PathLike) -> dict:
    """The root attributes of the store at ``path``, read without zarr and checked: one-line errors for a
    missing path, something that is not an e2data store, and a schema this version does not read."""
    if is_url(path):  # object stores: store/remote.py
        from .remote import holds_objects, root_metadata

        meta = root_metadata(str(path))
        if meta is None:
            if not holds_objects(str(path)):
                raise E2DataError(f"no store at {path}: nothing is stored there (convert data first, or pass --store)")
            raise E2DataError(f"{path} is not an e2data store (no zarr.json with e2data attributes)")
    else:
        p = Path(path)
        if not p.exists():
            raise E2DataError(f"no store at {p}: the path does not exist (convert data first, or pass --store)")
        try:
            meta = json.loads((p / "zarr.json").read_bytes())
        except (OSError, ValueError):
            meta = None
    attrs = meta.get("attributes") if isinstance(meta, dict) else None
    if not isinstance(attrs, dict) or ROOT_ATTR not in attrs:
        raise E2DataError(f"{path} is not an e2data store (no zarr.json with e2data attributes)")
    schema = attrs[ROOT_ATTR].get("schema") if isinstance(attrs[ROOT_ATTR], dict) else None
    if schema != CURRENT:
        hint = " (written by an older e2data: convert it again)" if schema in OLDER else ""
        raise E2DataError(f"{path}: unsupported store schema {schema!r}, expected {CURRENT!r}{hint}")
    return attrs


def open_group(path: str | os.PathLike, mode: str = "r") -> zarr.Group:
    """The zarr root group of a store that ``root_attributes`` has checked."""
    import zarr

    try:
        root = zarr.open_group(str(path), mode=mode, zarr_format=3, storage_options=_options(path))
    except Exception as exc:  # corrupt metadata, unreachable URL, ...
        raise E2DataError(f"cannot open store {path}: {exc}") from None
    if is_url(path):  # object stores: list segments as they are now, not as cached (store/remote.py)
        from .remote import forget_listings

        forget_listings(root)
    return root


def open_root(path: str | os.PathLike, mode: str = "r") -> zarr.Group:
    """Open an existing store's root group; clear one-line errors for missing or foreign paths."""
    root_attributes(path)
    return open_group(path, mode)


def create_or_open(path: str | os.PathLike) -> zarr.Group:
    """Open ``path`` for appending, creating a new store there if it does not exist.

    Refuses an existing directory that is not an e2data store, and paths that cannot be written."""
    import zarr

    if is_url(path):  # object stores: store/remote.py
        from .remote import check_bucket, store_state

        check_bucket(str(path))
        state = store_state(str(path))
        if state == "foreign":
            raise E2DataError(f"--out {path} holds objects that are not an e2data store; choose another path")
        if state == "store":
            return open_root(path, mode="r+")
    else:
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise E2DataError(f"--out {p} exists and is a file, not an e2data store directory")
        if p.exists() and any(p.iterdir()) and not is_store(p) and not _is_bare_group(p):
            raise E2DataError(f"--out {p} is an existing directory that is not an e2data store; choose another path")
        parent = p if p.exists() else p.parent
        while not parent.exists():
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise E2DataError(f"--out {p} is not writable (no write permission on {parent})")
        if is_store(p):
            return open_root(p, mode="r+")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise E2DataError(f"--out {p}: cannot create directory: {exc.strerror}") from None
    try:
        root = zarr.open_group(str(path), mode="a", zarr_format=3, storage_options=_options(path))
    except Exception as exc:
        try:  # another process (a shard of the same run) created the group between our check and our create
            root = zarr.open_group(str(path), mode="r+", zarr_format=3, storage_options=_options(path))
        except Exception:
            raise E2DataError(f"cannot create store {path}: {exc}") from None
    if SEGMENTS not in root:
        try:
            root.create_group(SEGMENTS)
        except Exception:  # another process created it first: fine
            if SEGMENTS not in root:
                raise
    if ROOT_ATTR not in root.attrs:  # written last: a directory becomes a store only once it is complete
        root.attrs[ROOT_ATTR] = {
            "schema": CURRENT,
            "version": __version__,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        }
    return root
