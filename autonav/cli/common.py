"""What every command shares: exit codes and the JSON writer."""

from __future__ import annotations

import json
import sys
from typing import Any

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_GOAL_NOT_REACHED = 4
EXIT_INTERRUPTED = 130


def emit(obj: Any) -> None:
    """One line of compact JSON on stdout (the ``--json`` output of every command)."""
    sys.stdout.write(json.dumps(obj, indent=None, separators=(",", ":")) + "\n")
