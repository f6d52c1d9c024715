"""The plugins built into retempo.

Each module registers through the same hooks (:mod:`retempo.hookspecs`) as a
third-party plugin, and is loaded first (``retempo.plugins.DEFAULT_PLUGINS``),
so its names take precedence:

- :mod:`.beats`: beat sources ``bpm``, ``file``, ``motion``, ``audio``;
- :mod:`.keyposes`: keypose detectors ``manual``, ``speed-minima``,
  ``variance-minima``;
- :mod:`.limits`: limit policies ``model``, ``margin``, ``override``;
- :mod:`.robots`: robot loaders for MJCF ``.xml`` and ``.mjcf`` files.
"""
