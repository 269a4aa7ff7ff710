"""What every subcommand shares: printing JSON."""

from __future__ import annotations

import json
from typing import Any

__all__ = ["print_json"]


def print_json(obj: Any) -> None:
    """One JSON object on one line (``default=str`` for paths and enums)."""
    print(json.dumps(obj, indent=None, default=str))
