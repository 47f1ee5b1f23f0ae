"""The sinks of a run from its spec: the live twin / HTML replay (meshcat) and the X-ray video."""

from __future__ import annotations

from typing import Any

from autonav.episode.spec import SinksSpec
from autonav.viz.meshcat_twin import TwinSink
from autonav.world import World


def make_sinks(spec: SinksSpec, world: World) -> tuple[list[Any], TwinSink | None]:
    """The sinks ``spec`` asks for, and the twin among them (its server stays up with ``view``)."""
    sinks: list[Any] = []
    twin = None
    if spec.view or spec.record:
        twin = TwinSink(world, record=spec.record, host=spec.host, follow=spec.follow)
        sinks.append(twin)
    if spec.video:
        from autonav.viz.video import VideoSink

        sinks.append(VideoSink(spec.video))
    return sinks, twin
