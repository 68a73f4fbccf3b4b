"""numba's ``njit``, with the compile cache that importing :mod:`iiwa_coop` chose.

Every kernel asks for ``cache=True``; where no folder can hold numba's cache
(``IIWA_COOP_NUMBA_CACHE=off``), the kernels compile without one instead of raising.
"""

from __future__ import annotations

import os
from typing import Any

import numba

CACHE_ON = os.environ.get("IIWA_COOP_NUMBA_CACHE") != "off"


def njit(*args: Any, **options: Any) -> Any:
    """``numba.njit`` with ``cache`` off where the cache has no folder."""
    if not CACHE_ON:
        options["cache"] = False
    return numba.njit(*args, **options)
