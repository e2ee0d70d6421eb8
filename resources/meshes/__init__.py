"""Bone meshes made by the project (app/panels/meshes.py), scaled to the segments."""
