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


def _writable(path: str) -> bool:
    """Whether ``path``, or the nearest folder above it that exists, can be written to."""
    while not _os.path.exists(path):
        parent = _os.path.dirname(path)
        if parent == path:
            return False
        path = parent
    return _os.access(path, _os.W_OK)


def _user_cache_home(env=_os.environ) -> str:
    """The user's cache folder: ``$XDG_CACHE_HOME``, else ``~/.cache`` (numba's and swapf's caches live there)."""
    return env.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")


def _numba_cache_fallback(env=_os.environ, here: str = _os.path.dirname(_os.path.abspath(__file__))):
    """A folder for numba's cache when it has none: ``cache=True`` kernels refuse to load ("no locator
    available") where neither the installed package (a read-only image, site-packages of another user)
    nor the user's cache (``~/.cache/numba``; no writable HOME in a container or on a robot) can be
    written. Returns the folder to use (under the temp folder), or None where numba can cache itself
    or ``NUMBA_CACHE_DIR`` is set."""
    if env.get("NUMBA_CACHE_DIR"):
        return None
    if all(_writable(_os.path.join(d, "__pycache__")) for d in (here, _os.path.join(here, "swapf"))):
        return None
    if _writable(_os.path.join(_user_cache_home(env), "numba")):
        return None
    return _private_temp_dir("swapf-numba-cache")


def _private_temp_dir(prefix: str) -> str:
    """A folder under the temp folder that only this user can write: numba unpickles the index files of its
    cache, so a folder another user could create first, or write to, would run their code. The per-user
    folder is reused when it is this user's and closed to others; else a fresh private one is made."""
    import stat
    import tempfile

    uid = getattr(_os, "getuid", None)
    if uid is not None:
        d = _os.path.join(tempfile.gettempdir(), f"{prefix}-{uid()}")
        try:
            _os.mkdir(d, 0o700)
        except FileExistsError:
            pass
        except OSError:
            d = None
        if d is not None:
            st = _os.lstat(d)
            if stat.S_ISDIR(st.st_mode) and st.st_uid == uid() and not st.st_mode & 0o077:
                return d
    return tempfile.mkdtemp(prefix=f"{prefix}-")


_fallback = _numba_cache_fallback()
if _fallback is not None:  # before numba is imported: it reads the variable then
    _os.environ["NUMBA_CACHE_DIR"] = _fallback

__all__ = ["taxonomy", "formats", "camera", "schema"]
