"""Field magnitude vs distance for each world's magnet: dipole model vs finite cylinder (magpylib).

Run: ``python experiments/physics_field_distance.py`` -> table and
``experiments/out/physics/field_distance.png``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from plotting import COLORS, figure, log_axes, save, style

from autonav.control import magnetics as mg
from autonav.sim.field import CylinderField
from autonav.world import resolve_world

OUT = Path(__file__).resolve().parent / "out" / "physics"


def main() -> None:
    w = resolve_world("branch-v1")
    m = w.magnet
    cyl = CylinderField(m.moment_A_m2, m.diameter_mm * 1e-3, m.length_mm * 1e-3)
    r = np.array([40, 50, 60, 80, 100, 120, 150, 200, 250, 300], float)
    n_a = np.array([0.0, 0.0, 1.0])
    rows = []
    for rr in r:
        ax = np.array([0, 0, rr * 1e-3])  # along the spin axis
        eq = np.array([rr * 1e-3, 0, 0])  # in the spin plane
        c = mg.min_field_over_cycle(m.moment_A_m2, ax)
        b_ax = [np.linalg.norm(cyl.exact_field(ax, n_a, th)) for th in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
        b_eq = [np.linalg.norm(cyl.exact_field(eq, n_a, th)) for th in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
        rows.append((rr, c * 1e3, min(b_ax) * 1e3, min(b_eq) * 1e3, max(b_eq) * 1e3))
    print(f"magnet {m.moment_A_m2:g} A m^2, {m.diameter_mm:g} x {m.length_mm:g} mm (N52-class); fields in mT")
    print(" r [mm]  dipole B_min  cylinder B_min axial  cylinder B_min radial  cylinder B_max radial (dipole 2c)")
    for rr, c, a, e, emax in rows:
        print(f"{rr:6.0f}  {c:12.3f}  {a:20.3f}  {e:21.3f}  {emax:10.3f} ({2 * c:.3f})")
    t = np.array(rows)
    fig, ax = figure()
    for k, (label, ls) in enumerate(
        [
            ("dipole, weakest over the cycle c(r)", "-"),
            ("cylinder, on the spin axis", "--"),
            ("cylinder, in the spin plane, weakest", "-."),
            ("cylinder, in the spin plane, strongest", ":"),
        ]
    ):
        ax.plot(t[:, 0], t[:, k + 1], ls, marker="o", ms=3, color=COLORS[k], label=label)
    log_axes(ax, x=True, y=True)
    style(ax, "distance from the magnet's centre, mm", "|B|, mT")
    save(
        fig,
        OUT / "field_distance.png",
        f"Field of the spinning magnet ({m.diameter_mm:g} x {m.length_mm:g} mm) vs distance",
    )
    print(f"wrote {OUT / 'field_distance.png'}")


if __name__ == "__main__":
    main()
