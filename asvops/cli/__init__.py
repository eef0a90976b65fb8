"""The ``asvops`` command: the root only composes one Typer module per command group.

Every :class:`~asvops.errors.AsvopsError` that reaches here becomes one clear message on stderr and exit
code 2, never a traceback.

The root is lazy: it knows each command by name and one line of help (:data:`COMMANDS`), and imports a command's
module only when that command runs (or its own help or completion is asked for). ``asvops --help``, ``--version``
and shell completion of the command names therefore start without numpy, scipy, numba, matplotlib or mcap.
Command modules keep their heavy imports inside the functions that need them, for the same reason.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import NamedTuple

import typer
from typer.core import TyperCommand, TyperGroup, TyperOption, _TyperParameter

from asvops import __version__
from asvops.errors import AsvopsError


class Entry(NamedTuple):
    """One command of the root: the module that defines it, a function importing it there and returning the object
    (a ``typer.Typer`` group, or a command function), and its one line of help for ``asvops --help``."""

    module: str
    load: Callable[[], object]
    help: str


# One static import per command (no import by a computed name: data never chooses what asvops imports).
def _run():
    from asvops.cli.run import app
    return app


def _sim():
    from asvops.cli.sim import sim
    return sim


def _plan():
    from asvops.cli.plan import plan
    return plan


def _profile():
    from asvops.cli.profile import app
    return app


def _devices():
    from asvops.cli.devices import app
    return app


def _replay():
    from asvops.cli.replay import app
    return app


def _calibrate():
    from asvops.cli.calibrate import app
    return app


def _bench():
    from asvops.cli.bench import bench
    return bench


def _campaign():
    from asvops.cli.campaign import campaign
    return campaign


#: The root's commands in the order ``asvops --help`` lists them. ``help`` is the command's own first line (a
#: test checks that each still matches its module), so that listing them needs none of the modules.
COMMANDS: dict[str, Entry] = {
    "run": Entry("asvops.cli.run", _run, "Run a mission on the vessel (or on the built-in mock vessel)."),
    "sim": Entry("asvops.cli.sim", _sim, "Simulate MISSION on a truth vessel and print a summary of the tracking."),
    "plan": Entry("asvops.cli.plan", _plan, "Plan MISSION from its start pose with the paper's bound (30) and the "
                  "feasible method (Remark 4.10)."),
    "profile": Entry("asvops.cli.profile", _profile, "Vessel profiles: check geometry and capability."),
    "devices": Entry("asvops.cli.devices", _devices, "Serial devices: watch one port, check a profile's ports."),
    "replay": Entry("asvops.cli.replay", _replay, "Look into recorded runs: summaries, reruns through the step "
                    "function, exports."),
    "calibrate": Entry("asvops.cli.calibrate", _calibrate, "Calibrate the vessel model from measurements."),
    "campaign": Entry("asvops.cli.campaign", _campaign, "Run a Monte Carlo campaign of simulated missions over what is "
                      "not known, on every core or on Ray."),
    "bench": Entry("asvops.cli.bench", _bench, "Time the in-loop numerics against reference solvers, side by side "
                   "in one run."),
}


def load_command(name: str):
    """The click command for ``asvops NAME``, built from its module (imported now)."""
    entry = COMMANDS[name]
    # the library logs; what a user must see it says through the CLI, so only errors reach stderr here. (Set up
    # here, not in main: --help, --version and completion run no library code and need not import logging.)
    import logging

    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    obj = entry.load()
    if isinstance(obj, typer.Typer):
        command = typer.main.get_group(obj)
    else:  # a command function: made exactly as ``app.command(name)(fn)`` would make it
        holder = typer.Typer()
        holder.command(name)(obj)
        command = typer.main.get_command_from_info(holder.registered_commands[0], pretty_exceptions_short=True,
                                                   rich_markup_mode=holder.rich_markup_mode)
    command.name = name
    return command


class _QuickCoercion:
    """typer's coercion of one parameter value, without importing pydantic where the answer is certain.

    This typer converts every value, defaults included, through a pydantic TypeAdapter, and importing pydantic for
    that costs more than a tenth of a second at every start, for values that need no conversion at all: no value,
    a string for a ``str`` parameter, a default that already has its type, a plain decimal number within the
    parameter's range, strings for a ``list[str]``, a string or path for a ``Path`` (typer's own path checks, which
    need no pydantic once it is a path), a value a ``parser`` accepts (typer calls the parser and keeps what it
    returns). Those are answered here exactly as typer answers them (a test checks the two against each other);
    anything else (a sign, an exponent, ``nan``, whitespace, a value out of range, a bad value and its message)
    goes to typer's own coercion, built on first need."""

    _INT = re.compile(r"[0-9]{1,15}")
    _FLOAT = re.compile(r"[0-9]{1,15}(\.[0-9]{1,15})?")

    def __init__(self, param) -> None:
        descriptor = param.type_descriptor
        info = descriptor.parameter_info
        kind = descriptor.annotation
        self.multi = bool(param.multiple or param.nargs == -1)
        plain = info.parser is None and not info.clamp
        self.scalar = kind if plain and not self.multi and param.nargs == 1 and kind in (str, int, float, bool) else None
        self.strings = plain and self.multi and param.nargs == 1 and kind == list[str]
        single = not self.multi and param.nargs == 1
        self.parser = info.parser if single and not info.clamp else None
        self.path = single and info.parser is None and kind is Path and info.path_type is None
        self.info = info
        self.low, self.high = info.min, info.max
        self._typer = None

    @classmethod
    def applies(cls, param) -> bool:
        try:
            info = param.type_descriptor.parameter_info
            return all(hasattr(info, a) for a in ("parser", "min", "max", "clamp")) and param.nargs is not None
        except AttributeError:  # another typer: leave its parameters alone
            return False

    def _in_range(self, value) -> bool:
        return (self.low is None or value >= self.low) and (self.high is None or value <= self.high)

    def coerce(self, value, param, ctx):
        if value is None:
            return () if self.multi else None
        kind = self.scalar
        if kind is str or kind is bool:
            if type(value) is kind:
                return value
        elif kind is not None:
            number = value if type(value) is kind else None
            if type(value) is str and (self._INT if kind is int else self._FLOAT).fullmatch(value):
                number = kind(value)
            if number is not None and self._in_range(number):
                return number
        elif self.strings and type(value) in (list, tuple) and all(type(v) is str for v in value):
            return list(value)
        elif self.parser is not None:
            try:
                return self.parser(value)
            except (ValueError, AssertionError):  # pydantic turns these into typer's message: typer says it
                pass
        elif self.path and isinstance(value, (str, Path)):
            from typer._param_types import coerce_cli_path

            # a string becomes Path(value), as pydantic makes it for typer; the checks are typer's own
            return coerce_cli_path(Path(value), self.info, path_type=Path, param=param, ctx=ctx)
        if self._typer is None:
            from typer._coercion import build_runtime_param

            self._typer = build_runtime_param(param.type_descriptor)
        return self._typer.coerce(value, param=param, ctx=ctx)


_typer_runtime_param = getattr(_TyperParameter, "get_runtime_param", None)


def _get_runtime_param(self):
    if getattr(self, "_runtime_param", None) is None and _QuickCoercion.applies(self):
        self._runtime_param = _QuickCoercion(self)
    return _typer_runtime_param(self)


if _typer_runtime_param is not None:
    _TyperParameter.get_runtime_param = _get_runtime_param


class _LazyCommands(MutableMapping):
    """``group.commands`` of the root: every name of :data:`COMMANDS` is a key from the start, its command is
    built (its module imported) when it is first looked up, so the root is an ordinary click group to whoever
    walks it."""

    def __init__(self) -> None:
        self._built: dict = {}

    def __getitem__(self, name: str):
        if name not in self._built:
            if name not in COMMANDS:
                raise KeyError(name)
            self._built[name] = load_command(name)
        return self._built[name]

    def __contains__(self, name: object) -> bool:
        return name in COMMANDS or name in self._built

    def __iter__(self):
        return iter([*COMMANDS, *(n for n in self._built if n not in COMMANDS)])

    def __len__(self) -> int:
        return len(list(iter(self)))

    def __setitem__(self, name: str, command) -> None:
        self._built[name] = command

    def __delitem__(self, name: str) -> None:
        raise TypeError("the root's commands are fixed by asvops.cli.COMMANDS")


class LazyGroup(TyperGroup):
    """A root group whose commands are imported on first use.

    Listing them (``--help``, completing a command name, "did you mean" for a mistyped one) uses the static
    table; resolving one to run it, show its help or complete its arguments imports its module."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._listing = False
        self._stubs = {name: TyperCommand(name, help=e.help) for name, e in COMMANDS.items()}
        self.commands = _LazyCommands()

    def list_commands(self, ctx) -> list[str]:
        return list(self.commands)

    def get_command(self, ctx, cmd_name: str):
        if self._listing and cmd_name in self._stubs:
            return self._stubs[cmd_name]
        return self.commands.get(cmd_name)

    def _listed(self, method, *args):
        self._listing = True
        try:
            return method(*args)
        finally:
            self._listing = False

    def format_help(self, ctx, formatter) -> None:
        if self.rich_markup_mode is None:
            return self._listed(super().format_help, ctx, formatter)
        _print_root_help(self, ctx)

    def parse_args(self, ctx, args: list[str]) -> list[str]:
        if not args and self.no_args_is_help and not ctx.resilient_parsing and self.rich_markup_mode is not None:
            # typer would print the help from its error handler, which imports its rich help module first
            _print_root_help(self, ctx)
            ctx.exit(2)
        return super().parse_args(ctx, args)

    def format_commands(self, ctx, formatter) -> None:
        return self._listed(super().format_commands, ctx, formatter)

    def shell_complete(self, ctx, incomplete: str):
        return self._listed(super().shell_complete, ctx, incomplete)


def _print_root_help(group: LazyGroup, ctx) -> None:
    """``asvops --help`` in the look of typer's rich help (usage, then an Options and a Commands panel), drawn
    here: typer's help module imports rich's Markdown, Syntax and Traceback (markdown-it, pygments), and rich's
    console alone takes a sixth of the start-up budget. The commands' own help is typer's."""
    import os
    import shutil
    import textwrap

    width = os.getenv("TERMINAL_WIDTH") or os.getenv("COLUMNS")
    width = int(width) if width and width.isdigit() else shutil.get_terminal_size((80, 24)).columns
    width = max(width, 40)
    stream = sys.stdout
    color = (os.getenv("FORCE_COLOR") or (stream.isatty() and not os.getenv("NO_COLOR"))
             and not os.getenv("_TYPER_FORCE_DISABLE_TERMINAL"))
    encoding = (getattr(stream, "encoding", None) or "").lower().replace("-", "")
    tl, tr, bl, br, h, v = "╭╮╰╯─│" if encoding.startswith("utf") else "++++-|"

    def style(text: str, code: str) -> str:
        return f"\033[{code}m{text}\033[0m" if color and text else text

    lines = ["", " " + style(group.get_usage(ctx), "1"), ""]
    if group.help:
        lines += [" " + line for line in textwrap.wrap(group.help.split("\n\n")[0], width - 2)] + [""]

    def panel(title: str, rows: list[tuple[str, str]]) -> None:
        inner = width - 4
        first = max(len(name) for name, _ in rows)
        second = max(inner - first - 2, 10)
        lines.append(style(f"{tl}{h} ", "2") + title + style(" " + h * max(width - len(title) - 5, 0) + tr, "2"))
        for name, text in rows:
            wrapped = textwrap.wrap(text, second) or [""]
            for k, part in enumerate(wrapped):
                cell = style(name.ljust(first), "1;36") if k == 0 else " " * first
                lines.append(f"{style(v, '2')} {cell}  {part.ljust(second)} {style(v, '2')}")
        lines.append(style(bl + h * (width - 2) + br, "2"))

    panel("Options", [(", ".join([*p.opts, *p.secondary_opts]), p.help or "") for p in group.get_params(ctx)
                      if isinstance(p, TyperOption) and not p.hidden])
    panel("Commands", [(name, entry.help) for name, entry in COMMANDS.items()])
    stream.write("\n".join(lines) + "\n\n")
    stream.flush()


# This typer renders every boolean flag with a type, "--mock <bool>", as if it took a value. A flag takes none:
# show no type for it (unless its declaration gives a metavar).
_display_type_rich = TyperOption.display_type_rich


def _flag_display_type(self: TyperOption, ctx) -> str | None:
    if self.is_flag and self.metavar is None:
        return None
    return _display_type_rich(self, ctx)


TyperOption.display_type_rich = _flag_display_type


def _version(value: bool) -> None:
    if value:
        sys.stdout.write(f"asvops {__version__}\n")
        raise typer.Exit()


app = typer.Typer(
    name="asvops",
    cls=LazyGroup,
    help="Field software for over-actuated autonomous surface vessels.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", is_eager=True, callback=_version,
                                 help="Print the version and exit."),
) -> None:
    """Field software for over-actuated autonomous surface vessels."""


_teardown_needed = True


def skip_teardown() -> None:
    """For a command whose work is done and written out (``run mission``: the recording closed, the vessel ended,
    the summary printed): the console entry point then ends the process at once. The interpreter's own teardown,
    with numba, LLVM and scipy loaded, takes a third of a second and only frees memory. Never in-process
    (``main(argv)``, as the tests call it), nor while a thread that is not a daemon still runs."""
    global _teardown_needed
    _teardown_needed = False


def _exit_now(code: object) -> None:
    import os
    import threading

    if not (code is None or isinstance(code, int)):
        return  # sys.exit("text"): Python prints it
    if any(t is not threading.main_thread() and not t.daemon for t in threading.enumerate()):
        return  # its work may not be done: the normal exit waits for it
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError, AttributeError):
            pass
    os._exit(code or 0)


def main(argv: list[str] | None = None) -> None:
    """Console entry point."""
    global _teardown_needed
    _teardown_needed = True
    try:
        app(args=argv, prog_name="asvops")
    except SystemExit as exc:
        if argv is None and not _teardown_needed:
            _exit_now(exc.code)
        raise
    except AsvopsError as exc:
        from asvops.cli._console import fail

        fail(str(exc))
    except KeyboardInterrupt:
        sys.exit(130)
    except BrokenPipeError:  # the reader went away (``| head``): what it wanted it has; leave quietly
        from asvops.cli._console import silence_broken_streams

        silence_broken_streams()
        sys.exit(0)
