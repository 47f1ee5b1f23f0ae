"""Biplane fluoroscopy: a second, lateral C-arm whose image gives the depth the first cannot see.

The simulated frontal C-arm projects along the twin's -z axis (:class:`~autonav.sim.xray.XRayCamera`).
A biplane system adds a second tube and detector at 90 degrees (a lateral view, LAO 90): here
it projects along the twin's x or y axis, across the lumen's course (:func:`lateral_view`).
It is modelled as the frontal camera of a *lateral world*, the same world turned
(:data:`R_LATERAL_TWIN`) so that the lateral beam runs along that world's -z: the renderer,
the detector, the fiducial calibration and the tracker are the frontal ones, unchanged. The
lateral image sees the twin's z and one horizontal axis; its tracker's estimate, turned back,
gives the frontal tracker's depth (:class:`LateralDepth`), at twice the dose (the clinical
trade: biplane localizes to under a millimetre where a single plane leaves depth to a prior).

Where the lateral view has not seen the robot for ``max_age_s`` (missed frames, the robot
seen end-on along the lateral beam), the depth falls back to the single-plane prior.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from autonav.errors import SettingsError
from autonav.geometry import LumenMesh
from autonav.messages import Frame
from autonav.perception.localize import Localization, Localizer
from autonav.perception.raydepth import nearest_chain
from autonav.perception.track import DepthModel, Tracker
from autonav.world import ImagingSpec, NamedPoint, TruthPiece, World

FloatArray = NDArray[np.float64]

# Twin -> lateral world, per beam axis. Either way y' = -z (the lateral image's up is the
# twin's up, so the depth is -y') and the beam runs along -z' = minus the named twin axis.
R_LATERAL_TWIN = {
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # x' = x, z' = y
    "x": np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]),  # x' = -y, z' = x
}


@dataclass(frozen=True)
class LateralView:
    """The lateral plane's geometry: its beam axis and the world as that C-arm sees it.

    Attributes
    ----------
    beam_axis : {"x", "y"}
        The twin axis the lateral beam runs along (perpendicular to the frontal beam, -z).
    R_lateral_twin : (3, 3) float
        Rotation from the twin frame to the lateral world's frame.
    world : World
        The world turned by ``R_lateral_twin`` (see :func:`lateral_view`).
    """

    beam_axis: str
    R_lateral_twin: FloatArray
    world: World

    def to_lateral(self, p_mm: FloatArray) -> FloatArray:
        """Twin-frame points or directions, (3,) or (n, 3), in the lateral world's frame."""
        return np.asarray(p_mm, float) @ self.R_lateral_twin.T

    def from_lateral(self, p_mm: FloatArray) -> FloatArray:
        """Lateral-world points or directions, (3,) or (n, 3), back in the twin frame."""
        return np.asarray(p_mm, float) @ self.R_lateral_twin


def lateral_view(world: World, beam_axis: str | None = None) -> LateralView:
    """``world`` as the lateral C-arm sees it: every mesh, point and fiducial turned.

    ``beam_axis`` None: across the lumen's longer horizontal extent (the beam along the
    shorter one), so that the lateral image sees the vessel's course side-on, as a lateral
    plane is set for an aorta running head to foot. The lateral detector has the frontal one's
    pixel size and image size, centred on the lumen's side view. Physics never runs in the
    turned world; it only feeds the lateral camera and its localizer.
    """
    lm = world.lumen
    v = np.asarray(lm.mesh.vertices, float)
    if beam_axis is None:
        ext = v.max(axis=0) - v.min(axis=0)
        beam_axis = "x" if ext[0] < ext[1] else "y"
    if beam_axis not in R_LATERAL_TWIN:
        raise SettingsError(f"the lateral beam runs along 'x' or 'y', got {beam_axis!r}")
    R = R_LATERAL_TWIN[beam_axis]

    def turn(p: tuple[float, float, float]) -> tuple[float, float, float]:
        q = R @ np.asarray(p, float)
        return (float(q[0]), float(q[1]), float(q[2]))

    mesh = trimesh.Trimesh(vertices=v @ R.T, faces=np.asarray(lm.mesh.faces), process=False)
    ends = np.asarray(lm.open_ends_mm, float).reshape(-1, 3)
    lumen = LumenMesh(mesh, lm.repairs, ends @ R.T, lm.source + " (lateral view)")
    im = world.imaging
    lo, hi = mesh.bounds
    cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])
    s = 1.0 / im.pixel_size_mm
    w, h = im.image_size_px
    imaging = ImagingSpec(
        im.pixel_size_mm, im.image_size_px, (w / 2.0 - s * cx, h / 2.0 + s * cy), 0.0, im.pulse_rate_pps
    )
    turned = dataclasses.replace(
        world,
        id=world.id + "-lateral",
        start=NamedPoint(world.start.name, turn(world.start.position_mm)),
        goals=tuple(NamedPoint(g.name, turn(g.position_mm)) for g in world.goals),
        fiducials=tuple(dataclasses.replace(f, position_mm=turn(f.position_mm)) for f in world.fiducials),
        imaging=imaging,
        truth_centerline=tuple(
            TruthPiece(turn(p.start_mm), turn(p.end_mm), p.radius_start_mm, p.radius_end_mm)
            for p in world.truth_centerline
        ),
        _lumen=lumen,
    )
    return LateralView(beam_axis, R, turned)


class LateralDepth:
    """The frontal tracker's depth from the lateral plane's latest estimate, else a fallback prior.

    Parameters
    ----------
    fallback : DepthModel
        The single-plane prior used while the lateral view has no fresh estimate (and kept
        in step with the robot: a lumen prior's chain state follows every frame).
    max_age_s : float
        A lateral estimate older than this, s, is not used.
    """

    def __init__(self, fallback: DepthModel, max_age_s: float = 0.5) -> None:
        if not (max_age_s > 0 and math.isfinite(max_age_s)):
            raise SettingsError(f"max_age_s must be positive, got {max_age_s!r}")
        self.fallback = fallback
        self.max_age_s = float(max_age_s)
        self.now_s = -math.inf
        self._seen: tuple[float, float, float] | None = None  # (t_s, z_mm, sigma_mm)

    def observe(self, t_s: float, z_mm: float | None, sigma_mm: float = 0.0) -> None:
        """The frame at ``t_s``: the lateral plane's depth (twin z, mm) with its sigma, or None unseen."""
        self.now_s = float(t_s)
        if z_mm is not None and math.isfinite(z_mm):
            self._seen = (float(t_s), float(z_mm), max(float(sigma_mm), 1e-3))

    def reset(self) -> None:
        self._seen = None
        self.now_s = -math.inf
        reset = getattr(self.fallback, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        z_f, s_f = self.fallback(x_mm, y_mm, sigma_xy_mm)
        if self._seen is not None and self.now_s - self._seen[0] <= self.max_age_s:
            z, sz = self._seen[1], self._seen[2]
            chains = getattr(self.fallback, "chains", None)
            if callable(chains):
                # The robot's centre is in the lumen: the lateral depth is kept to the beam's
                # nearest chain of feasible centres (a lagging lateral track, a robot falling
                # fast at the start, would otherwise put it below the floor).
                ch = chains(x_mm, y_mm)
                if ch:
                    c = nearest_chain(ch, z)
                    a, b = sorted((float(c.near_mm[2]), float(c.far_mm[2])))
                    z = min(max(z, a), b)
            return z, sz
        return z_f, s_f


class BiplaneLocalizer:
    """Two localizers, one per plane: the lateral one's estimate sets the frontal tracker's depth.

    ``step`` takes the frontal :class:`~autonav.messages.Frame` with the lateral one in its
    ``lateral`` field (a frame without one is a single-plane frame) and returns the frontal
    :class:`Localization`. Everything else (``tracker``, ``cal``, ``detector``) is the frontal
    localizer's.
    """

    def __init__(self, frontal: Localizer, lateral: Localizer, depth: LateralDepth) -> None:
        if frontal.tracker.depth is not depth:
            raise SettingsError("the frontal localizer's tracker must take its depth from the LateralDepth given")
        self.frontal = frontal
        self.lateral = lateral
        self.depth = depth
        self.last_lateral: Localization | None = None

    @property
    def tracker(self) -> Tracker:
        """The frontal plane's tracker (the estimate the navigator uses)."""
        return self.frontal.tracker

    def step(self, frame: Frame) -> Localization:
        """Process one biplane frame pair (the lateral first: its depth enters the frontal update)."""
        if frame.lateral is not None:
            lb = self.lateral.step(frame.lateral)
            self.last_lateral = lb
            e = lb.estimate
            seen = e.valid and lb.measurement_mm is not None
            z = -float(e.position_mm[1]) if seen else None  # lateral y' = -twin z
            sigma = math.sqrt(max(float(e.covariance_mm2[1, 1]), 0.0)) if seen else 0.0
            self.depth.observe(frame.time_s, z, sigma)
        else:
            self.depth.observe(frame.time_s, None)
        return self.frontal.step(frame)

    def __getattr__(self, name: str) -> Any:
        # Anything not biplane-specific is the frontal plane's (the calibration, the detector).
        # Only reached for names the instance lacks; "frontal" itself before __init__ set it.
        if name == "frontal":
            raise AttributeError(name)
        return getattr(self.frontal, name)
