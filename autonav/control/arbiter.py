"""Arbiters: what stands between the policy and the actuation (identity by default)."""

from __future__ import annotations

from autonav.messages import DesiredMotion, Estimate, OperatorInput


class IdentityArbiter:
    """Passes the policy's motion through unchanged (the autonomous loop)."""

    name = "identity"

    def __call__(
        self, motion: DesiredMotion, est: Estimate, operator: OperatorInput | None, t_s: float
    ) -> DesiredMotion:
        return motion
