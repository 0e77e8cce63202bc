"""swapf.localize: formats, geometry and the semantic particle filters.

This package is the dependency-light core of swapf (numpy, scipy, OpenCV): the taxonomies, the file
formats every stage reads and writes, the camera conventions, and the particle filters. ``seg`` and
``pipelines`` build on it; it imports neither.
"""

__all__ = ["taxonomy", "formats", "camera", "schema"]
