"""Reading validated TOML into plain values, with errors that name the file, the key path and the value.

Profiles and missions share it: a :class:`Table` hands out its keys one by one with a type and a check, and
:meth:`Table.finish` refuses any key nobody asked for, suggesting the closest known name.

The files are data from anywhere (a colleague's laptop, a mail attachment), so nothing here trusts them: a path
that cannot even be looked at, a file that is not UTF-8 text, a document nested deeper than the parser can go or
with a dotted name the parser would take minutes over, an integer too big for a float, a string with terminal
control characters, a key that only looks like a known one, a value whose repr would fill the screen: each ends
as one :class:`~asvops.errors.ConfigError` naming the file and the key, never a traceback or a hang.
"""

from __future__ import annotations

import datetime as _dt
import difflib
import math
import re
import reprlib
import stat as _stat
import tomllib
import unicodedata
from pathlib import Path
from typing import Any, Callable

from asvops.errors import ConfigError

_MAX_FILE_BYTES = 1 << 20

# A UTF-8 byte-order mark is what Windows editors put in front of "UTF-8" files; TOML is UTF-8 and the mark carries
# no information, so it is dropped rather than reported as "invalid statement at line 1, column 1". UTF-16 and
# UTF-32 marks mean the file was saved in another encoding: that is said plainly.
_UTF8_BOM = b"\xef\xbb\xbf"
_OTHER_BOMS = ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
               (b"\xfe\xff", "UTF-16"))

# tomllib takes time quadratic in the number of parts of a dotted key or table name: a 40 kB line
# "a.a.a…a = 1" of 20 000 parts takes about 20 s, a 1 MB one over an hour. No asvops key has more than four parts,
# so a chain of 32 parts (bare or quoted keys joined by dots) is refused before the parser sees it. The pattern is
# possessive and only starts where a chain can start, so scanning a megabyte stays linear.
_MAX_KEY_PARTS = 32
_DOTTED_CHAIN = re.compile(r"""(?<![A-Za-z0-9_"'.-])(?:(?:[A-Za-z0-9_-]++|"[^"\n]*+"|'[^'\n]*+')[ \t]*+\.[ \t]*+)"""
                           rf"{{{_MAX_KEY_PARTS}}}")

_MAX_NAME_CHARS = 200
_MAX_TEXT_CHARS = 10_000

# How a value is shown in a message: enough to recognise it, never a screenful (a 100 000-element array, a
# string of a megabyte) nor a recursion through a deeply nested array.
_repr = reprlib.Repr()
_repr.maxlevel = 3
_repr.maxlist = 8
_repr.maxdict = 4
_repr.maxstring = 80
_repr.maxother = 80
if hasattr(_repr, "maxlong"):
    _repr.maxlong = 40


def show(value: object) -> str:
    """A short, escaped repr of ``value`` for an error message (control characters come out as escapes)."""
    try:
        return _repr.repr(value)
    except (RecursionError, ValueError):  # ValueError: an int with more digits than Python will print
        return f"<{_type_name(value)}>"


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_KEY_OR_ITEM = re.compile(r"[A-Za-z0-9_-]+(\[\d+\])?")


def show_key(name: str) -> str:
    """A key as it appears in a key path: bare keys as they are; any other key quoted, with invisible and control
    characters (zero-width spaces, direction overrides, escape sequences) written as ``\\uXXXX`` so that two keys
    that look the same on screen are told apart and nothing reaches the terminal raw."""
    if _BARE_KEY.fullmatch(name):
        return name
    return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in name) + '"'


def _lookalike(key: str) -> str:
    """A note for a key from the file with a character outside ASCII (every key asvops knows is ASCII), so that a
    homoglyph (Cyrillic а for Latin a) or an invisible character is named instead of leaving two keys that look
    the same on screen."""
    odd = next((c for c in key if ord(c) > 127 or not c.isprintable()), None)
    if odd is None:
        return ""
    return f"it contains U+{ord(odd):04X} {unicodedata.name(odd, 'an unnamed character').lower()}, not ASCII"


def _check_path(p: Path, name: str) -> None:
    """Refuse a path that does not name a readable regular file, saying which way it is wrong."""
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(name, None, "no such file") from None
    except NotADirectoryError:
        raise ConfigError(name, None, "no such file (a part of the path is not a folder)") from None
    except ValueError:  # an embedded NUL: no file can have that name
        raise ConfigError(name, None, "no such file (the path contains a NUL character)") from None
    except OSError as exc:  # a name too long, a symlink loop, a folder that may not be entered
        raise ConfigError(name, None, f"cannot be opened: {exc.strerror or exc}") from None
    if _stat.S_ISDIR(st.st_mode):
        raise ConfigError(name, None, "not a regular file (it is a folder); expected a TOML file")
    if not _stat.S_ISREG(st.st_mode):
        raise ConfigError(name, None, "not a regular file (a device, a pipe or a socket); expected a TOML file")
    if st.st_size > _MAX_FILE_BYTES:
        raise ConfigError(name, None, f"file is {st.st_size} bytes; a profile or mission is at most {_MAX_FILE_BYTES}")


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning every way it can be unreadable into a ConfigError naming the file."""
    name = str(path)
    try:
        p = Path(path)
    except TypeError:
        raise ConfigError(repr(path), None, "not a file path") from None
    _check_path(p, name)
    try:
        # read at most one byte past the limit: a file can grow after stat, and /proc-like files report size 0
        with open(p, "rb") as fh:
            raw = fh.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(name, None, f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > _MAX_FILE_BYTES:
        raise ConfigError(name, None, f"file is over {_MAX_FILE_BYTES} bytes; a profile or mission is at most "
                          f"{_MAX_FILE_BYTES}")
    for bom, encoding in _OTHER_BOMS:
        if raw.startswith(bom):
            raise ConfigError(name, None, f"not UTF-8: the file starts with a {encoding} byte-order mark; "
                              "expected TOML in UTF-8 (save it as UTF-8)")
    raw = raw.removeprefix(_UTF8_BOM)
    if not raw.strip():
        raise ConfigError(name, None, "the file is empty")
    if b"\x00" in raw:
        raise ConfigError(name, None, "not a text file (contains NUL bytes); expected TOML")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(name, None, f"not a text file (not UTF-8 at byte {exc.start}); expected TOML") from None
    chain = _DOTTED_CHAIN.search(text)
    if chain is not None:
        line = text.count("\n", 0, chain.start()) + 1
        raise ConfigError(name, None, f"not usable TOML: a dotted key or table name at line {line} has more than "
                          f"{_MAX_KEY_PARTS} parts")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(name, None, f"not valid TOML: {exc}") from None
    except RecursionError:  # tomllib recurses once per nested array or inline table
        raise ConfigError(name, None, "not usable TOML: arrays or tables are nested too deeply") from None
    except ValueError as exc:  # Python refuses to convert a decimal integer of more than 4300 digits
        raise ConfigError(name, None, f"not usable TOML: {exc}") from None
    return data


def _type_name(value: object) -> str:
    if isinstance(value, _dt.datetime):
        return "a date-time"
    if isinstance(value, _dt.date):
        return "a date"
    if isinstance(value, _dt.time):
        return "a time of day"
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__)


def _as_float(value: float) -> float | None:
    """``float(value)``, or None when an integer is too large for a float (TOML integers are unbounded here)."""
    try:
        return float(value)
    except OverflowError:
        return None


# Characters refused in names and text: C0/C1 controls (escape sequences rewrite the terminal) and, in names, the
# invisible format characters (zero-width spaces and joiners, bidirectional overrides that show text reversed).
_BIDI_CONTROLS = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u200e\u200f\u061c")


def _bad_char(text: str, *, multiline: bool) -> str | None:
    for c in text:
        if multiline and c in "\n\t":
            continue
        category = unicodedata.category(c)
        if category == "Cc" or c in _BIDI_CONTROLS or (not multiline and category in ("Cf", "Zl", "Zp")):
            return c
    return None


class Table:
    """One TOML table being read: ``take`` each known key, then ``finish`` to refuse the rest."""

    def __init__(self, data: object, path: str, file: str | None) -> None:
        if not isinstance(data, dict):
            raise ConfigError(file, path or None, f"expected a table, got {_type_name(data)} {show(data)}")
        self.data = data
        self.path = path
        self.file = file
        self._taken: set[str] = set()

    def key(self, name: str) -> str:
        # "kp[1]" is built here from a key this code asked for; a key from the file (an unknown one) is shown
        # quoted when it is not a plain bare key
        shown = name if _KEY_OR_ITEM.fullmatch(name) else show_key(name)
        return f"{self.path}.{shown}" if self.path else shown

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
                note = _lookalike(hint[0]) if hint else ""
                typo = f" (is {hint[0]!r} a typo for it?{' I' + note[1:] if note else ''})" if hint else ""
                raise self.error(name, f"missing{typo}; expected {expected}")
            return default
        return self.data[name]

    def _wrong(self, name: str, value: object, expected: str) -> ConfigError:
        return self.error(name, f"got {_type_name(value)} {show(value)}; expected {expected}")

    def number(self, name: str, default: Any = ..., *, check: Callable[[float], bool] | None = None,
               expected: str = "a number") -> float:
        value = self.raw(name, default, expected=expected)
        if value is None:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._wrong(name, value, expected)
        number = _as_float(value)
        if number is None:
            digits = int(value.bit_length() * math.log10(2)) + 1
            raise self.error(name, f"got an integer of about {digits} digits, too large for a number; expected "
                             f"{expected}")
        if not math.isfinite(number):
            raise self.error(name, f"got {number!r}; expected a finite number ({expected})")
        if check is not None and not check(number):
            raise self.error(name, f"got {show(value)}; expected {expected}")
        return number

    def integer(self, name: str, default: Any = ..., *, check: Callable[[int], bool] | None = None,
                expected: str = "an integer") -> int:
        value = self.raw(name, default, expected=expected)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self._wrong(name, value, expected)
        if check is not None and not check(value):
            raise self.error(name, f"got {show(value)}; expected {expected}")
        return value

    def string(self, name: str, default: Any = ..., *, choices: tuple[str, ...] | None = None,
               expected: str = "a string", text: bool = False) -> str:
        """A string; ``text`` allows line breaks and tabs and a longer value (descriptions), otherwise it is a
        one-line name. Control characters are refused in both (they would rewrite the terminal that shows them),
        and in names also invisible format characters."""
        value = self.raw(name, default, expected=expected)
        if value is None:
            return value
        if not isinstance(value, str):
            raise self._wrong(name, value, expected)
        if choices is not None and value not in choices:
            hint = difflib.get_close_matches(value, choices, n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise self.error(name, f"got {show(value)}; expected one of {', '.join(map(repr, choices))}{extra}")
        if name not in self.data:
            return value  # a default is the program's own (or the file's name, which the user typed)
        limit = _MAX_TEXT_CHARS if text else _MAX_NAME_CHARS
        if len(value) > limit:
            raise self.error(name, f"got a string of {len(value)} characters ({show(value)}); expected {expected} "
                             f"of at most {limit} characters")
        bad = _bad_char(value, multiline=text)
        if bad is not None:
            what = unicodedata.name(bad, "a control character")
            raise self.error(name, f"got {show(value)}, which contains U+{ord(bad):04X} ({what.lower()}); expected "
                             f"{expected} without control or invisible characters")
        return value

    def boolean(self, name: str, default: Any = ...) -> bool:
        value = self.raw(name, default, expected="true or false")
        if not isinstance(value, bool):
            raise self._wrong(name, value, "true or false")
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
            raise self._wrong(name, value, shape)
        if length is not None and len(value) != length:
            raise self.error(name, f"got {len(value)} values {show(value)}; expected {shape}")
        out = []
        for i, item in enumerate(value):
            number = None
            if not isinstance(item, bool) and isinstance(item, (int, float)):
                number = _as_float(item)
            if number is None or not math.isfinite(number):
                raise self.error(f"{name}[{i}]", f"got {_type_name(item)} {show(item)}; expected finite {expected}")
            if check is not None and not check(number):
                raise self.error(f"{name}[{i}]", f"got {show(item)}; expected {expected}")
            out.append(number)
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
                note = f" ({_lookalike(name)})" if _lookalike(name) else ""
                raise self.error(name, f"unknown key{note}{extra} (known keys here: {known})")
