"""Robot models: the helical swimmer and the NdFeB bead, cycle-averaged (SI inside).

Parameters come from the world's ``[robot]`` table, with the physics reference's values as
defaults (shared/reference/physics.md, sections 2 and 3). Friction and wall-contact drag
are lumped parameters to identify on the real phantom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autonav.errors import SettingsError
from autonav.world import RobotSpec

G = 9.81


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of one robot (SI).

    Attributes
    ----------
    kind : {"helix", "bead"}
    radius_m, length_m : float
        Envelope radius and length, m.
    moment_A_m2 : float
        Magnetic moment, A m^2.
    volume_m3 : float
        Material volume, m^3 (a helix is mostly fluid: its filament fills ``fill`` of the envelope).
    density_kg_m3 : float
    m_per_rev : float
        Advance per revolution in the lumen (k_v, slip included), m.
    rot_drag_N_m_s : float
        Rotational drag c_eff about the axis, N m s (sets the step-out frequency).
    handedness : int
        +1 right-handed, -1 left-handed.
    mu_static, mu_kinetic : float
        Wall friction coefficients.
    slide_drag_N_s_m : float
        Lumped drag of sliding along a wall, N s/m.
    roll_efficiency : float
        Rolling without slip = 1 (bead), fraction for a helix rolling sideways on a floor.
    """

    kind: str
    radius_m: float
    length_m: float
    moment_A_m2: float
    volume_m3: float
    density_kg_m3: float
    m_per_rev: float
    rot_drag_N_m_s: float
    handedness: int
    mu_static: float = 0.3
    mu_kinetic: float = 0.25
    slide_drag_N_s_m: float = 0.01
    roll_efficiency: float = 0.5

    def __post_init__(self) -> None:
        for name in ("radius_m", "length_m", "moment_A_m2", "volume_m3", "density_kg_m3", "slide_drag_N_s_m"):
            if not getattr(self, name) > 0:
                raise SettingsError(f"RobotParams.{name} must be positive, got {getattr(self, name)}")
        if self.kind == "helix" and (self.m_per_rev <= 0 or self.rot_drag_N_m_s <= 0):
            raise SettingsError("a helix needs positive m_per_rev and rot_drag_N_m_s")

    def submerged_weight_N(self, fluid_density_kg_m3: float) -> float:
        return (self.density_kg_m3 - fluid_density_kg_m3) * self.volume_m3 * G

    def step_out_hz(self, b_min_T: float) -> float:
        """Step-out frequency from the weakest field of the cycle (conservative in an elliptic field)."""
        if self.kind != "helix":
            return math.inf
        return self.moment_A_m2 * b_min_T / (2 * math.pi * self.rot_drag_N_m_s)


# Reference values (physics.md 2.1, 2.4, 3) for what a world does not give.
HELIX_FILL = 0.35  # filament volume / envelope volume of a soft helix
DEFAULT_MM_PER_REV = 0.78
DEFAULT_ROT_DRAG = 5.6e-11


def params_from_spec(spec: RobotSpec, viscosity_Pa_s: float = 1e-3) -> RobotParams:
    """Physics parameters for a world's robot; rotational drag scales with viscosity from water's."""
    r = spec.radius_mm * 1e-3
    length = spec.length_mm * 1e-3
    if spec.kind == "bead":
        vol = 4.0 / 3.0 * math.pi * r**3
        return RobotParams(
            kind="bead",
            radius_m=r,
            length_m=2 * r,
            moment_A_m2=spec.magnetic_moment_A_m2,
            volume_m3=vol,
            density_kg_m3=spec.density_kg_m3,
            m_per_rev=2 * math.pi * r,
            rot_drag_N_m_s=8 * math.pi * viscosity_Pa_s * r**3,
            handedness=1,
            roll_efficiency=0.8,
        )
    vol = HELIX_FILL * math.pi * r**2 * length
    drag_water = spec.rot_drag_N_m_s or DEFAULT_ROT_DRAG
    return RobotParams(
        kind="helix",
        radius_m=r,
        length_m=length,
        moment_A_m2=spec.magnetic_moment_A_m2,
        volume_m3=vol,
        density_kg_m3=spec.density_kg_m3,
        m_per_rev=(spec.mm_per_rev or DEFAULT_MM_PER_REV) * 1e-3,
        rot_drag_N_m_s=drag_water * viscosity_Pa_s / 1e-3,
        handedness=spec.handedness,
        roll_efficiency=0.1,
    )
