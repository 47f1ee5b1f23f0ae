"""``python -m autonav.cli``: the same tool as ``autonav``."""

from autonav.cli import main

raise SystemExit(main())
