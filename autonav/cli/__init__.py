"""The ``autonav`` command-line tool.

One module per command group, registered from one explicit table (:data:`COMMAND_GROUPS`),
so ``autonav``, ``python -m autonav`` and ``python -m autonav.cli`` build the same parser.
Every command prints JSON on stdout with ``--json`` where it outputs data, and exits non-zero
with a one-line error on stderr on bad input (exit 2). Library code never imports this package.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any

from autonav.cli import assist, bench, perception, planning, run, sim, worlds
from autonav.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_GOAL_NOT_REACHED,
    EXIT_INFEASIBLE,
    EXIT_OK,
    StopSignals,
    normalize_argv,
)
from autonav.errors import AutonavError, Interrupted

__all__ = [
    "COMMAND_GROUPS",
    "EXIT_BAD_INPUT",
    "EXIT_GOAL_NOT_REACHED",
    "EXIT_INFEASIBLE",
    "EXIT_OK",
    "build_parser",
    "main",
]

# The command table, in the order ``--help`` lists them: (group, its register function).
COMMAND_GROUPS: tuple[tuple[str, Callable[[Any], None]], ...] = (
    ("worlds", worlds.register),  # worlds, show
    ("planning", planning.register),  # centerline, plan
    ("sim", sim.register),  # sim
    ("run", run.register),  # run
    ("assist", assist.register),  # assist
    ("perception", perception.register),  # detect, track
    ("bench", bench.register),  # bench list | generate | run | report | compare
)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="autonav", description="Autonomous X-ray-guided magnetic microrobot navigation")
    sub = ap.add_subparsers(dest="command", required=True)
    for _, register in COMMAND_GROUPS:
        register(sub)
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit status (0 ok, 2 bad input, 3 infeasible, 4 goal not reached,
    130 SIGINT, 143 SIGTERM)."""
    with StopSignals() as stop, warnings.catch_warnings():
        if not sys.warnoptions and not os.environ.get("AUTONAV_WARNINGS"):
            # Library warnings (NumPy, OpenCV bindings, trimesh) are not messages for the user:
            # errors name the problem. python -W or AUTONAV_WARNINGS=1 shows them.
            warnings.simplefilter("ignore")
        command = "?"
        try:
            ap = build_parser()
            try:
                a = ap.parse_args(normalize_argv(sys.argv[1:] if argv is None else argv))
            except SystemExit as exc:  # --help (0) or a usage error (2, argparse named it on stderr)
                return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
            command = a.command
            code = int(a.func(a))
        except KeyboardInterrupt as exc:
            sig = stop.received or (exc if isinstance(exc, Interrupted) else Interrupted(signal.SIGINT))
            sys.stderr.write(f"autonav {command}: interrupted ({sig.signal_name})\n")
            return sig.exit_code
        except BrokenPipeError:
            # The reader went away (``autonav plan ... | head``): stop quietly, as a Unix tool would.
            with contextlib.suppress(OSError):
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 128 + 13  # SIGPIPE
        except (AutonavError, ValueError, LookupError, OSError) as exc:
            if stop.received is not None:  # an error while shutting down after a signal
                sys.stderr.write(f"autonav {command}: interrupted ({stop.received.signal_name})\n")
                return stop.received.exit_code
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            sys.stderr.write(f"autonav {command}: error: {msg}\n")
            return EXIT_BAD_INPUT
        except Exception:
            # A signal that landed inside a library can come out as another exception (an
            # import cut short); after a signal, report the signal. Otherwise it is a bug: raise.
            if stop.received is None:
                raise
            sys.stderr.write(f"autonav {command}: interrupted ({stop.received.signal_name})\n")
            return stop.received.exit_code
        if stop.received is not None:  # the command handled the signal itself (stopped, wrote its summary)
            return stop.received.exit_code
        return code
