"""Reading validated TOML into plain values, with errors that name the file, the key path and the value.

Profiles and missions share it: a :class:`Table` hands out its keys one by one with a type and a check, and
:meth:`Table.finish` refuses any key nobody asked for, suggesting the closest known name.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path
from typing import Any, Callable

from asvops.errors import ConfigError

_MAX_FILE_BYTES = 1 << 20


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning every way it can be unreadable into a ConfigError naming the file."""
    p = Path(path)
    name = str(path)
    if not p.exists():
        raise ConfigError(name, None, "no such file")
    if not p.is_file():
        raise ConfigError(name, None, "not a regular file")
    try:
        size = p.stat().st_size
        if size > _MAX_FILE_BYTES:
            raise ConfigError(name, None, f"file is {size} bytes; a profile or mission is at most {_MAX_FILE_BYTES}")
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(name, None, f"cannot read: {exc.strerror or exc}") from None
    if not raw.strip():
        raise ConfigError(name, None, "the file is empty")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(name, None, "not a text file (not UTF-8); expected TOML") from None
    if "\x00" in text:
        raise ConfigError(name, None, "not a text file (contains NUL bytes); expected TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(name, None, f"not valid TOML: {exc}") from None


def _type_name(value: object) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__)


class Table:
    """One TOML table being read: ``take`` each known key, then ``finish`` to refuse the rest."""

    def __init__(self, data: object, path: str, file: str | None) -> None:
        if not isinstance(data, dict):
            raise ConfigError(file, path or None, f"expected a table, got {_type_name(data)} {data!r}")
        self.data = data
        self.path = path
        self.file = file
        self._taken: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def error(self, name: str | None, problem: str) -> ConfigError:
        return ConfigError(self.file, self.key(name) if name else (self.path or None), problem)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = ..., *, expected: str = "a value") -> Any:
        self._taken.add(name)
        if name not in self.data:
            if default is ...:
                unknown = [k for k in self.data if k not in self._taken]
                hint = difflib.get_close_matches(name, unknown, n=1, cutoff=0.6)
                typo = f" (is {hint[0]!r} a typo for it?)" if hint else ""
                raise self.error(name, f"missing{typo}; expected {expected}")
            return default
        return self.data[name]

    def number(self, name: str, default: Any = ..., *, check: Callable[[float], bool] | None = None,
               expected: str = "a number") -> float:
        value = self.raw(name, default, expected=expected)
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(name, f"got {_type_name(value)} {value!r}; expected {expected}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(name, f"got {value!r}; expected a finite number ({expected})")
        if check is not None and not check(value):
            raise self.error(name, f"got {value!r}; expected {expected}")
        return value

    def integer(self, name: str, default: Any = ..., *, check: Callable[[int], bool] | None = None,
                expected: str = "an integer") -> int:
        value = self.raw(name, default, expected=expected)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(name, f"got {_type_name(value)} {value!r}; expected {expected}")
        if check is not None and not check(value):
            raise self.error(name, f"got {value!r}; expected {expected}")
        return value

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] | None = None,
               expected: str = "a string") -> str:
        value = self.raw(name, default, expected=expected)
        if value is None:
            return value
        if not isinstance(value, str):
            raise self.error(name, f"got {_type_name(value)} {value!r}; expected {expected}")
        if choices is not None and value not in choices:
            hint = difflib.get_close_matches(value, choices, n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise self.error(name, f"got {value!r}; expected one of {', '.join(map(repr, choices))}{extra}")
        return value

    def boolean(self, name: str, default: Any = ...) -> bool:
        value = self.raw(name, default, expected="true or false")
        if not isinstance(value, bool):
            raise self.error(name, f"got {_type_name(value)} {value!r}; expected true or false")
        return value

    def numbers(self, name: str, length: int | None, default: Any = ..., *,
                check: Callable[[float], bool] | None = None, expected: str = "numbers",
                scalar_ok: bool = False) -> tuple[float, ...]:
        """An array of ``length`` finite numbers (or one number repeated, when ``scalar_ok``)."""
        shape = f"an array of {length} {expected}" if length else f"an array of {expected}"
        value = self.raw(name, default, expected=shape)
        if scalar_ok and length and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * length
        if not isinstance(value, list):
            raise self.error(name, f"got {_type_name(value)} {value!r}; expected {shape}")
        if length is not None and len(value) != length:
            raise self.error(name, f"got {len(value)} values {value!r}; expected {shape}")
        out = []
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)) or not math.isfinite(item):
                raise self.error(f"{name}[{i}]", f"got {_type_name(item)} {item!r}; expected {expected}")
            if check is not None and not check(float(item)):
                raise self.error(f"{name}[{i}]", f"got {item!r}; expected {expected}")
            out.append(float(item))
        return tuple(out)

    def table(self, name: str, default: Any = ...) -> "Table":
        value = self.raw(name, default, expected="a table")
        return Table(value, self.key(name), self.file)

    def tables(self, name: str, *, min_count: int = 0, expected: str = "an array of tables") -> list["Table"]:
        value = self.raw(name, expected=expected)
        if not isinstance(value, list):
            raise self.error(name, f"got {_type_name(value)}; expected {expected} ([[{self.key(name)}]])")
        if len(value) < min_count:
            raise self.error(name, f"got {len(value)} entries; expected at least {min_count}")
        return [Table(item, f"{self.key(name)}[{i}]", self.file) for i, item in enumerate(value)]

    def finish(self) -> None:
        """Refuse any key that was not read: a typo must never be silently ignored."""
        for name in self.data:
            if name not in self._taken:
                hint = difflib.get_close_matches(name, sorted(self._taken), n=1, cutoff=0.6)
                extra = f"; did you mean {hint[0]!r}?" if hint else ""
                known = ", ".join(sorted(self._taken)) or "none"
                raise self.error(name, f"unknown key{extra} (known keys here: {known})")
