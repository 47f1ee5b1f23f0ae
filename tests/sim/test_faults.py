"""Fault settings: the --faults string."""

from __future__ import annotations

import pytest

from autonav.errors import SettingsError
from autonav.sim.faults import FaultSettings


def test_parse_and_refuse():
    f = FaultSettings.parse("drop=0.3, spike_ms=80,hide_s=2")
    assert (f.drop, f.spike_ms, f.hide_s, f.false_positive) == (0.3, 80.0, 2.0, 0.0) and f.any
    assert not FaultSettings.parse(None).any and not FaultSettings.parse("").any
    with pytest.raises(SettingsError, match="unknown fault 'dorp'"):
        FaultSettings.parse("dorp=0.3")
    with pytest.raises(SettingsError, match="not a number"):
        FaultSettings.parse("drop=lots")
    with pytest.raises(SettingsError, match="fraction"):
        FaultSettings.parse("drop=1.5")
    with pytest.raises(SettingsError, match="key=value"):
        FaultSettings.parse("drop")
