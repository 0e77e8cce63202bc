"""swapf.localize: formats, geometry and the semantic particle filters.

This package is the dependency-light core of swapf (numpy, scipy, OpenCV): the taxonomies, the file
formats every stage reads and writes, the camera conventions, and the particle filters. ``seg`` and
``pipelines`` build on it; it imports neither.
"""

import os as _os

# numba's parallel loops run on OpenMP, whose idle workers by default spin for a while after each loop;
# on a 2-core machine that slows the numpy code that follows (measured here, scratch: an ESS of
# 40,000 weights, 0.1 ms alone, took 4.8 ms right after a motion step). Passive waiting costs one
# thread wake-up per loop (microseconds). OpenMP reads this when it loads (with numba's first parallel
# loop, or with torch, which shares the runtime): a program that imports torch first keeps the default
# (the CLI does so for its torch-only commands). Set the variable yourself to choose otherwise.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__all__ = ["taxonomy", "formats", "camera", "schema"]
