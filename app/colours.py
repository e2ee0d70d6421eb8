"""The colours of the knee models, shared by every panel and the report.

One colour per model everywhere (matplotlib's tab10, without the grey kept for imposed
DoFs), so a model looks the same in the window, its screenshots and its report.
"""

MODEL_COLOURS = {"none": "#1f77b4", "spherical": "#ff7f0e", "hinge": "#2ca02c",
                 "parallel": "#d62728", "parallel_soft": "#9467bd", "coupling": "#8c564b",
                 "elastic": "#e377c2"}
#: The comparison (reference bone poses, the lab's angles or a baseline model).
REFERENCE_COLOUR = "#000000"
#: Points, lines and text of a DoF the model imposes (not estimated).
IMPOSED_COLOUR = "#9a9a9a"


def model_rgb(code):
    """The model's colour as an (r, g, b) tuple of 0-255 ints (black when unknown)."""
    value = MODEL_COLOURS.get(code, "#000000").lstrip("#")
    return tuple(int(value[i:i + 2], 16) for i in (0, 2, 4))
