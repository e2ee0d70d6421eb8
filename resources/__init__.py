"""Data shipped with KneeMKO: presets, demo study, meshes (read with importlib.resources)."""
