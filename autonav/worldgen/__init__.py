"""World generators: families of phantoms with exact truth, deterministic from a seed.

- :mod:`~autonav.worldgen.build`: closed channel meshes (manifold3d) and the world folder writer;
- :mod:`~autonav.worldgen.maze`: perfect and braided mazes (recursive backtracker, Kruskal);
- :mod:`~autonav.worldgen.tree`: trunk-and-cones trees and binary Murray trees, flat or 3-D;
- :mod:`~autonav.worldgen.tube`: smooth tortuous tubes with stenoses and aneurysms, flat or 3-D.

Each generator returns the world's spec and its exact truth; ``.write(folder)`` writes a world
folder (``world.toml``, meshes, ``truth.json``) that ``autonav show`` opens, ``.world(folder)``
loads it back validated.
"""
