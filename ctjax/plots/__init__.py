"""Plots (matplotlib, at the edge of ctjax: they import the library, never the reverse).

One module per subject; each figure function takes arrays and a path, writes a PNG
atomically (``ctjax.io.atomic_path``) and returns the path.
"""
