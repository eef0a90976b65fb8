"""The ``asvops`` command: the root only composes one Typer module per command group.

Every :class:`~asvops.errors.AsvopsError` that reaches here becomes one clear message on stderr and exit
code 2, never a traceback.
"""

from __future__ import annotations

import logging
import sys

import typer

from asvops.cli import plan, profile, run, sim
from asvops.cli import bench
from asvops.cli import devices
from asvops.cli import calibrate
from asvops.cli import replay
from asvops.cli._console import fail, silence_broken_streams
from asvops.errors import AsvopsError

app = typer.Typer(
    name="asvops",
    help="Field software for over-actuated autonomous surface vessels.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(profile.app, name="profile")
app.add_typer(devices.app, name="devices")
app.command("sim")(sim.sim)
app.command("plan")(plan.plan)
app.add_typer(run.app, name="run")
app.add_typer(replay.app, name="replay")
app.command("bench")(bench.bench)
app.add_typer(calibrate.app, name="calibrate")


def main(argv: list[str] | None = None) -> None:
    """Console entry point."""
    # the library logs; what a user must see it says through the CLI, so only errors reach stderr here
    logging.basicConfig(level=logging.ERROR, format="%(levelname)s %(name)s: %(message)s")
    try:
        app(args=argv, prog_name="asvops")
    except AsvopsError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        sys.exit(130)
    except BrokenPipeError:  # the reader went away (``| head``): what it wanted it has; leave quietly
        silence_broken_streams()
        sys.exit(0)
