"""The terminal: one stdout console, one stderr console, and the one way errors leave the program."""

from __future__ import annotations

import json
import sys
from typing import NoReturn

import numpy as np
from rich.console import Console
from rich.markup import escape

out = Console(highlight=False)
err = Console(stderr=True, highlight=False)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``code`` (2: the user's input is wrong)."""
    err.print(f"[bold red]error:[/] {escape(message)}", markup=True, soft_wrap=True)  # "[drag]" is text
    sys.exit(code)


def _jsonable(value: object) -> object:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def print_json(obj: object) -> None:
    """One JSON object on stdout, plain (no colour, no wrapping), so scripts can parse it."""
    sys.stdout.write(json.dumps(obj, default=_jsonable) + "\n")
    sys.stdout.flush()
