"""The ``kneemko`` command, above both layers: the headless verbs call ``solver`` (and
``app.report`` for reports), the GUI lives in ``app``; ``solver`` never imports either."""
