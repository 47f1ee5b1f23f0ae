"""World generators: families of phantoms with exact truth, deterministic from a seed.

- :mod:`~autonav.worldgen.build`: closed channel meshes (manifold3d) and the world folder writer;
- :mod:`~autonav.worldgen.maze`: perfect and braided mazes (recursive backtracker, Kruskal).
"""
