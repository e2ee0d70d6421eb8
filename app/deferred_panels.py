"""The window's panels by key, some of them built after the window's first paint.

The 3D scene and the curves sit in a dock that is not shown at start (the trial's dock
is in front of it) and cost about 0.4 s of the GUI thread to build (VTK's render window
and meshes, six pyqtgraph plots): the window shows the demo first and builds them next
(:class:`app.main_window.MainWindow`). Until then a placeholder holds their place.

:class:`Panels` is the ``dict`` the rest of the application and the tests read
(``window.panels["scene"]``): reading a panel not built yet builds it at once, so no
reader ever sees a placeholder. Both panels catch up with the study on their own when
built late (what is loaded, solved, selected, the time cursor).
"""

from __future__ import annotations

#: Minimum sizes (px) of the deferred panels, which their placeholders take too: the
#: hidden dock is laid out, and its layout saved, for whichever holds the place then.
MINIMUM_SIZES = {"scene": (240, 180), "curves": (68, 85)}


class Panels(dict):
    """Panels by key; a deferred one is built on first read or by :meth:`build_next`.

    ``values()`` and ``items()`` build every deferred panel first (a caller iterating
    over the panels means all of them, e.g. a screenshot rendering each); ``keys()``,
    iteration, ``in`` and ``len`` count them without building them.
    """

    def __init__(self):
        super().__init__()
        self._pending = {}  # key -> build(): the panel, put in its place

    # -------------------------------------------------------------- deferring
    def defer(self, key, build):
        """Build ``key`` later with ``build()`` (which also puts it in its place)."""
        self._pending[key] = build

    def pending(self):
        """Keys of the panels not built yet, in the order they were deferred."""
        return list(self._pending)

    def build(self, key):
        """The panel ``key``, built now if it was deferred."""
        build = self._pending.pop(key, None)
        if build is not None:
            dict.__setitem__(self, key, build())
        return dict.__getitem__(self, key)

    def build_next(self):
        """Build the first deferred panel; returns whether any is left to build."""
        if self._pending:
            self.build(next(iter(self._pending)))
        return bool(self._pending)

    def build_all(self):
        while self._pending:
            self.build_next()

    def drop_pending(self):
        """Never build the deferred panels (the window closes)."""
        self._pending.clear()

    def built(self):
        """The panels built so far (nothing is built by asking)."""
        return list(dict.values(self))

    # ------------------------------------------------------------- dict reads
    def __getitem__(self, key):
        return self.build(key) if key in self._pending else dict.__getitem__(self, key)

    def get(self, key, default=None):
        if key in self._pending:
            return self.build(key)
        return dict.get(self, key, default)

    def __contains__(self, key):
        return key in self._pending or dict.__contains__(self, key)

    def __iter__(self):
        return iter(self.keys())

    def __len__(self):
        return dict.__len__(self) + len(self._pending)

    def keys(self):
        return [*dict.keys(self), *(k for k in self._pending if not dict.__contains__(self, k))]

    def values(self):
        self.build_all()
        return dict.values(self)

    def items(self):
        self.build_all()
        return dict.items(self)
