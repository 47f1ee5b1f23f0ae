"""Closed-loop runs on the simulator with flat settings: what ``autonav run`` and the experiments call.

:func:`run_episode` turns :class:`RunSettings` into an :class:`~autonav.episode.spec.EpisodeSpec`,
builds the episode (:func:`~autonav.episode.builder.build_episode`) and runs it
(:func:`~autonav.episode.loop.run_loop`); the summary it returns is the result's JSON
(``autonav run --json``). Display and recording are sinks handed in by the caller.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from autonav.control.settings import ControlSettings, MPCSettings
from autonav.episode.assets import WorldAssets, centerline_for
from autonav.episode.builder import build_episode
from autonav.episode.loop import Clock, FrameRecord, OperatorSource, RunSink, run_loop
from autonav.episode.metrics import RunLog, lateral_errors
from autonav.episode.spec import (
    PERCEPTIONS,
    ActuationSpec,
    EpisodeSpec,
    EstimatorSpec,
    PerceptionSpec,
    PolicySpec,
    RigSpec,
    SafetySpec,
)
from autonav.sim.faults import FaultSettings
from autonav.world import World

__all__ = [
    "PERCEPTIONS",
    "FrameRecord",
    "RunLog",
    "RunSettings",
    "RunSink",
    "centerline_for",
    "lateral_errors",
    "run_episode",
]


@dataclass(frozen=True)
class RunSettings:
    """Settings of a closed-loop run.

    Attributes
    ----------
    goal : str or None
        Goal name (the world's first goal when None), or several separated by commas, visited in
        turn (``"END,LEFT"``: the seed's left -> right -> left run).
    controller : str
        "mpc", "nmpc" or "pursuit".
    seed : int
    max_time_s : float
    pps : float or None
        Imaging (and control) rate, pulses per second (the world's when None).
    start_jitter_mm, noise_mm_per_sqrt_s : float
        Randomness of the simulated rig.
    perception : {"xray", "truth"}
        Simulated X-ray frames through the detector and tracker, or the true position.
    detector : {"learned", "classical"}
    mode : {"cine", "ds"}
        Display of the simulated C-arm.
    dose_photons_per_px : float
        Dose per pulse.
    lost_timeout_s : float
        The supervisor stops the magnet when the robot is unseen for longer, s.
    auto_calibrate : bool
        Calibrate image <-> twin from the fiducials in the first frame (else: the nominal map).
    faults : FaultSettings
    depth : {"lumen", "centerline", "start"}
        Where the estimate's depth comes from under single-plane X-ray
        (:class:`~autonav.episode.spec.EstimatorSpec`).
    flow_mean_mm_s, flow_pulse_hz, flow_pulse_amplitude : float
        Background flow down the lumen from the start's end (:class:`~autonav.episode.spec.RigSpec`).
    planes : {1, 2}
        X-ray planes: 1, or 2 for biplane (a lateral C-arm's image gives the depth).
    magnification : bool
        Under a cone-beam C-arm, weigh in the depth from the robot's apparent size.
    placement : {"auto", "below", "above"}
        Where the magnet rides (:class:`~autonav.episode.spec.ActuationSpec`).
    """

    goal: str | None = None
    controller: str = "mpc"
    seed: int = 0
    max_time_s: float = 120.0
    pps: float | None = None
    start_jitter_mm: float = 0.3
    noise_mm_per_sqrt_s: float = 0.02
    field_model: str = "cylinder"
    perception: str = "xray"
    detector: str = "learned"
    mode: str = "cine"
    dose_photons_per_px: float = 2000.0
    lost_timeout_s: float = 0.5
    auto_calibrate: bool = True
    faults: FaultSettings = field(default_factory=FaultSettings)
    depth: str = "lumen"
    flow_mean_mm_s: float = 0.0
    flow_pulse_hz: float = 0.0
    flow_pulse_amplitude: float = 0.0
    planes: int = 1
    magnification: bool = True
    placement: str = "auto"

    def __post_init__(self) -> None:
        self.spec("settings")  # validates every field through the component specs

    def spec(self, world: str) -> EpisodeSpec:
        """The :class:`~autonav.episode.spec.EpisodeSpec` of a run with these settings on ``world``."""
        return EpisodeSpec(
            world=world,
            seed=self.seed,
            goal=self.goal,
            max_time_s=self.max_time_s,
            pps=self.pps,
            perception=PerceptionSpec(
                self.perception, self.detector, self.mode, self.dose_photons_per_px, self.auto_calibrate, self.planes
            ),
            estimator=EstimatorSpec(depth=self.depth, magnification=self.magnification),
            policy=PolicySpec(self.controller),
            actuation=ActuationSpec(placement=self.placement),
            safety=SafetySpec(self.lost_timeout_s),
            rig=RigSpec(
                self.field_model,
                self.start_jitter_mm,
                self.noise_mm_per_sqrt_s,
                self.flow_mean_mm_s,
                self.flow_pulse_hz,
                self.flow_pulse_amplitude,
            ),
            faults=self.faults,
        )


def run_episode(
    world: World,
    settings: RunSettings | None = None,
    control: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
    perception: str | None = None,
    on_frame: Callable[[dict[str, Any]], None] | None = None,
    sinks: Sequence[RunSink] = (),
    *,
    assets: WorldAssets | None = None,
    clock: Clock | None = None,
    operator: OperatorSource | None = None,
) -> tuple[dict[str, Any], RunLog]:
    """Run the robot to the goal on the simulator; returns the summary (``autonav run --json``) and the log.

    ``perception`` overrides ``settings.perception`` ("xray" or "truth"). Ctrl-C (KeyboardInterrupt)
    stops the magnet first, closes the sinks (a recording is saved) and returns the summary with
    reason "interrupted".
    """
    rs = settings or RunSettings()
    if perception is not None and perception != rs.perception:
        rs = RunSettings(**{**rs.__dict__, "perception": perception})
    ep = build_episode(rs.spec(world.id), world=world, assets=assets, control_settings=control, mpc=mpc)
    result, log = run_loop(ep, clock=clock, operator=operator, sinks=sinks, on_frame=on_frame)
    return result.to_json(), log
