"""Per-world derived data, built once per world per process: geometry, centerline, route index, contact.

:meth:`WorldAssets.of` keeps the assets on the :class:`~autonav.world.World` object itself
(the way the world keeps its geometry), so they live exactly as long as the world and no
process-wide, ``id()``-keyed cache grows with every world a benchmark loads. Building is
serialized by a lock, so threads that share a world build it once.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from autonav.control.contact import ContactModel, load_direction
from autonav.control.robots import params_from_spec
from autonav.geometry import LumenGeometry
from autonav.perception.depth import CenterlineDepth
from autonav.perception.raydepth import BranchIndex
from autonav.planning.centerline import CenterlineGraph, extract_centerline
from autonav.planning.route import RouteIndex
from autonav.world import World

_LOCK = threading.Lock()


@dataclass(frozen=True)
class WorldAssets:
    """What every run on one world shares, read-only.

    Attributes
    ----------
    world : World
    geometry : LumenGeometry
        Voxel mask, SDF and wall samples of the lumen.
    centerline : CenterlineGraph
    route_index : RouteIndex
        The centerline's planning index.
    depth : CenterlineDepth
        The lumen's depth under each image point (single-plane fluoroscopy's prior).
    branch_index : BranchIndex
        Which centerline branch a point is on.
    """

    world: World = field(repr=False)
    geometry: LumenGeometry = field(repr=False)
    centerline: CenterlineGraph = field(repr=False)
    route_index: RouteIndex = field(repr=False)
    depth: CenterlineDepth = field(repr=False)
    branch_index: BranchIndex = field(repr=False)
    _contact: dict[tuple[float, ...], ContactModel] = field(default_factory=dict, repr=False)

    @classmethod
    def build(cls, world: World) -> WorldAssets:
        """Build the assets of ``world`` (extracts the centerline: seconds for a large lumen)."""
        cl = extract_centerline(world.lumen, geometry=world.geometry)  # one voxelization per world
        pts, rad = cl.all_points()
        return cls(world, world.geometry, cl, RouteIndex.of(cl), CenterlineDepth(pts, rad), BranchIndex(cl))

    @classmethod
    def of(cls, world: World) -> WorldAssets:
        """The world's assets, built on first use and kept on the world."""
        with _LOCK:
            hit = world.__dict__.get("_assets")
            if hit is None:
                hit = cls.build(world)
                world.__dict__["_assets"] = hit  # a frozen dataclass: cached like its geometry
        return hit  # type: ignore[no-any-return]

    def contact_model(self, magnet_offset_mm: tuple[float, float, float]) -> ContactModel:
        """The contact model for the world's robot with the magnet at this nominal offset (cached)."""
        key = tuple(float(x) for x in magnet_offset_mm)
        with _LOCK:
            cm = self._contact.get(key)
            if cm is None:
                w = self.world
                robot = params_from_spec(w.robot, w.fluid.viscosity_Pa_s)
                u = load_direction(robot, w.fluid.density_kg_m3, w.magnet.moment_A_m2, np.asarray(key))
                cm = ContactModel(self.geometry, w.robot.radius_mm, u)
                self._contact[key] = cm
        return cm


def centerline_for(world: World) -> CenterlineGraph:
    """The world's centerline graph, extracted once per world (:meth:`WorldAssets.of`)."""
    return WorldAssets.of(world).centerline
