"""The built-in worlds, installed as the package data ``autonav.builtin_worlds``.

Each folder holds a ``world.toml`` and its meshes; ``generate.py`` regenerates the seed's
phantoms. Nothing here is imported at run time: :func:`autonav.world.worlds_dir` only
locates this folder.
"""
