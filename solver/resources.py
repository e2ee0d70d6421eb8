"""Access to the files shipped in the ``resources`` package (importlib.resources)."""

from __future__ import annotations

import json
from importlib import resources as _res


def resource_path(*parts):
    """A Traversable for ``resources/<parts...>``."""
    p = _res.files("resources")
    for part in parts:
        p = p / part
    return p


def load_json(*parts):
    """Parse a JSON file shipped in ``resources``."""
    return json.loads(resource_path(*parts).read_text(encoding="utf-8"))
