"""Small suites with known truth for the benchmark tests (seconds, not minutes)."""

from __future__ import annotations

import pytest

TINY = """
name = "tiny"
timeout_s = 120
[[worlds]]
name = "maze"
family = "maze"
grid = { algorithm = ["prim", "wilson"] }
params = { rows = 2, cols = 3 }
[[worlds]]
name = "murray"
family = "murray"
params = { depth = 1, root_diameter_mm = 4.0, length_per_radius = 6.0 }
[[tasks]]
kind = "centerline"
[[tasks]]
kind = "plan"
[[tasks]]
kind = "loop"
strata = ["maze"]
share = 0.5
controllers = ["mpc", "pursuit"]
perception = "truth"
max_time_s = 30.0
"""


@pytest.fixture
def tiny_text() -> str:
    return TINY


@pytest.fixture
def tiny_file(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY, encoding="utf-8")
    return p
