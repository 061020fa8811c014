"""Versioned, language-neutral store schemas (JSON). The writer and `validate` both read them."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

CURRENT = "e2data/v3"


@cache
def load(name: str = CURRENT) -> dict:
    """Return the schema description for ``name`` (e.g. 'e2data/v3')."""
    version = name.split("/")[-1]
    return json.loads(resources.files(__package__).joinpath(f"{version}.json").read_text())
