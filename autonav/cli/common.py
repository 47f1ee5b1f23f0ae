"""What every command shares: exit codes and the JSON writer."""

from __future__ import annotations

import argparse
import json
import math
import re
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

from autonav.errors import Interrupted, SettingsError
from autonav.validate import number, range_text

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_GOAL_NOT_REACHED = 4
EXIT_INTERRUPTED = 130


def emit(obj: Any) -> None:
    """One line of compact JSON on stdout (the ``--json`` output of every command)."""
    sys.stdout.write(json.dumps(obj, indent=None, separators=(",", ":")) + "\n")


# A value that starts with a minus: a negative number or an X,Y,Z list ("-40,0,0", "-1e-3,2,3").
_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d)[\d.eE+\-]*(,[+\-]?[\d.eE+\-]*)*$")


def normalize_argv(argv: Sequence[str]) -> list[str]:
    """Join ``--opt -40,0,0`` into ``--opt=-40,0,0`` so negative coordinates work as documented.

    argparse reads a token that starts with ``-`` as an option unless it is a plain negative
    number, so ``--start -40,0,0`` would fail with "expected one argument".
    """
    out: list[str] = []
    for tok in argv:
        prev = out[-1] if out else ""
        if _NEGATIVE_VALUE.match(tok) and prev.startswith("--") and prev != "--" and "=" not in prev:
            if not _NEGATIVE_VALUE.match(prev):
                out[-1] = f"{prev}={tok}"
                continue
        out.append(tok)
    return out


def arg_number(
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    integer: bool = False,
) -> Callable[[str], Any]:
    """An argparse ``type=``: a finite number in the range, else argparse's exit 2 naming the option."""
    rng = range_text(lo, hi, lo_open, hi_open, unit)

    def parse(text: str) -> float | int:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {rng}, got {text!r}") from None
        try:
            number("value", v, lo, hi, lo_open=lo_open, hi_open=hi_open, integer=integer)
        except SettingsError:
            raise argparse.ArgumentTypeError(f"must be a finite number in {rng}, got {text!r}") from None
        return int(v) if integer else v

    parse.__name__ = "integer" if integer else "number"
    return parse


SEED = arg_number(0, 2**63 - 1, integer=True)


class StopSignals:
    """SIGINT and SIGTERM raise :class:`~autonav.errors.Interrupted` once; later ones wait for the shutdown.

    The first signal unwinds the command through its ``finally`` blocks (the loop stops the
    magnet, the sinks write their recordings, the servers are stopped); a second one during
    that shutdown is ignored so that it completes. A library that swallows the exception
    (a bare ``except:`` in an import) cannot lose the signal: :meth:`check`, called once per
    frame by the commands that loop, raises it again.
    """

    current: StopSignals | None = None  # the handlers installed now (one ``main`` at a time)

    def __init__(self) -> None:
        self.received: Interrupted | None = None
        self._old: dict[int, Any] = {}

    def check(self) -> None:
        """Raise the signal received, if any (a safe point in a loop)."""
        if self.received is not None:
            raise self.received

    def _handler(self, signum: int, _frame: Any) -> None:
        if self.received is not None:
            return
        self.received = Interrupted(signum)
        raise self.received

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        StopSignals.current = self
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        StopSignals.current = None


def check_stop() -> None:
    """Raise a stop signal received by the running command (no-op outside ``main``)."""
    if StopSignals.current is not None:
        StopSignals.current.check()
