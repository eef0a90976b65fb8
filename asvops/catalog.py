"""Where profiles and missions are found by name: the user's profiles folder first, then the shipped ones.

A name is what people type instead of a path (``usna-sim``, ``mill-creek``): a profile ``NAME`` is the file
``NAME.toml`` in a profiles folder, a mission ``NAME`` is ``missions/NAME.toml`` in it. Two folders are searched,
in this order:

1. the user's: ``$ASVOPS_PROFILES`` when it is set, else ``$XDG_CONFIG_HOME/asvops/profiles``
   (``~/.config/asvops/profiles``);
2. the shipped ones, package data of asvops (``asvops/data/profiles``), found with :mod:`importlib.resources`
   so that they are there in a normal install as in a checkout.

This module is deliberately light (the standard library and nothing else): shell completion lists these names
on every TAB, and the CLI's "did you mean" messages come from here, so neither may pay for numpy or scipy.
:mod:`asvops.profiles` uses it to resolve names; it never reads a file's contents.
"""

from __future__ import annotations

import difflib
import os
from importlib import resources
from pathlib import Path

ENV = "ASVOPS_PROFILES"
KINDS = ("profile", "mission")
_SUBFOLDER = {"profile": "", "mission": "missions"}


def shipped_folder() -> Path:
    """The shipped profiles folder (package data); its ``missions/`` holds the shipped missions."""
    folder = resources.files("asvops").joinpath("data", "profiles")
    if not isinstance(folder, Path):  # a zipped import: asvops is installed as files, by pip, always
        raise RuntimeError(f"asvops's shipped profiles are not on the file system ({folder!r})")
    return folder


def user_folder() -> Path:
    """The user's profiles folder: ``$ASVOPS_PROFILES``, else ``$XDG_CONFIG_HOME/asvops/profiles``
    (``~/.config/asvops/profiles``). It need not exist."""
    env = os.environ.get(ENV)
    if env:
        return Path(env).expanduser()
    config = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(config) / "asvops" / "profiles"


def _check(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return _SUBFOLDER[kind]


def folders(kind: str) -> list[Path]:
    """The folders searched for a ``kind`` ("profile" or "mission") by name, first first."""
    sub = _check(kind)
    return [user_folder() / sub, shipped_folder() / sub]


def is_name(text: str | os.PathLike) -> bool:
    """Whether ``text`` reads as a name rather than a path: no folder separator and no file extension."""
    s = os.fspath(text)
    return (bool(s) and "/" not in s and "\\" not in s and "\x00" not in s and not Path(s).suffix
            and s not in (".", ".."))


def _stems(folder: Path) -> list[str]:
    try:
        return sorted(p.stem for p in folder.glob("*.toml") if p.is_file())
    except OSError:  # an unreadable user folder is an empty one
        return []


def shipped_names(kind: str) -> list[str]:
    """Names of the shipped profiles or missions, sorted."""
    return _stems(shipped_folder() / _check(kind))


def user_names(kind: str) -> list[str]:
    """Names in the user's folder, sorted (empty when there is no such folder)."""
    return _stems(user_folder() / _check(kind))


def names(kind: str) -> list[str]:
    """Every name that resolves, the user's and the shipped, sorted, each once."""
    return sorted(set(user_names(kind)) | set(shipped_names(kind)))


def find(kind: str, name: str) -> Path | None:
    """The file a name stands for (the user's folder before the shipped one), or None."""
    if not is_name(name):
        return None
    for folder in folders(kind):
        path = folder / f"{name}.toml"
        try:
            if path.is_file():
                return path
        except (OSError, ValueError):  # a name the OS cannot look up (a NUL in it, too long): not there
            continue
    return None


def resolve(kind: str, path_or_name: str | os.PathLike) -> Path:
    """The file ``path_or_name`` means: a path as given, or a name (``usna-sim``: no folder, no extension) looked
    up in the user's profiles folder, then in the shipped ones (:func:`find`). A file of that exact name in the
    current folder is taken as given. A name found nowhere is refused (ConfigError) with the closest names and the
    list of what there is. Only the file system is asked, never a file's contents: ``run --mock`` resolves the
    mission with this before the profile loader (and numpy) is imported, to start the mock vessel at once."""
    from asvops.errors import ConfigError  # imports nothing itself

    p = Path(path_or_name)
    name = os.fspath(path_or_name)
    if not is_name(name):
        return p
    if _exists(p, file=True):
        return p
    found = find(kind, name)
    if found is not None:
        return found
    if _exists(p):  # a folder of that name: the loader says what is wrong with it
        return p
    raise ConfigError(None, None, unknown(kind, name))


def _exists(p: Path, *, file: bool = False) -> bool:
    """``p.exists()`` (``p.is_file()``), False for a path the OS cannot even look up (a NUL in it, a name too
    long, a loop): the loader then says which."""
    try:
        return p.is_file() if file else p.exists()
    except (OSError, ValueError):
        return False


def closest(name: str, known: list[str]) -> list[str]:
    """The names ``name`` is most likely a typo of (difflib's similarity, at least 0.6, and within 0.1 of the best
    one), else those it is a part of (``tank`` → ``tank-setpoint``); at most three, best first."""
    scores = {k: difflib.SequenceMatcher(None, k, name).ratio() for k in known}
    ranked = sorted(known, key=lambda k: -scores[k])
    best = scores[ranked[0]] if ranked else 0.0
    close = [k for k in ranked if scores[k] >= 0.6 and scores[k] >= best - 0.1]
    if not close and len(name) >= 3:
        close = [k for k in ranked if name.lower() in k.lower()]
    return close[:3]


def suggest(kind: str, name: str) -> str:
    """The closest names to ``name``, and what there is: ``did you mean mill-creek? shipped missions: …``."""
    close = closest(name, names(kind))
    text = f"did you mean {' or '.join(close)}? " if close else ""
    text += f"shipped {kind}s: {', '.join(shipped_names(kind)) or 'none'}"
    mine = user_names(kind)
    if mine:
        text += f"; yours ({user_folder() / _check(kind)}): {', '.join(mine)}"
    return text


def unknown(kind: str, name: str) -> str:
    """What to say about a name that resolves to nothing, e.g. ``no mission named mill-crek (and no such file);
    did you mean mill-creek? shipped missions: mill-creek, paper-sim-move, tank-setpoint``."""
    return f"no {kind} named {name} (and no such file); {suggest(kind, name)}"


def complete(kind: str, incomplete: str) -> list[str]:
    """Shell completion: the names that start with ``incomplete`` (none: the shell completes file paths)."""
    try:
        return [n for n in names(kind) if n.startswith(incomplete)]
    except Exception:  # completion must never print a traceback into someone's prompt
        return []


def complete_profile(incomplete: str) -> list[str]:
    """``autocompletion=`` for a PROFILE argument or a ``--profile`` option."""
    return complete("profile", incomplete)


def complete_mission(incomplete: str) -> list[str]:
    """``autocompletion=`` for a MISSION argument."""
    return complete("mission", incomplete)
