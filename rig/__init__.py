"""rig package."""
from models.numba_cache import configure as _configure_numba_cache

_configure_numba_cache()
