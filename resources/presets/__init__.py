"""Presets: stiffness matrices, marker sets, joint geometry."""
