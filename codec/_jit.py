"""The one place where numba options are set for every kernel of the codec.

``cache=True`` writes compiled kernels next to the sources (``__pycache__``) so a node's second
start does not compile; ``nogil=True`` lets a receiver thread decode while another reads the
socket; ``fastmath`` stays off so results are bit-identical across runs and machines, which the
determinism tests and the two ends of a link rely on. Set ``NUMBA_DISABLE_JIT=1`` to run the
kernels as plain Python (the tests do, once).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

JIT_OPTIONS: dict[str, Any] = {"cache": True, "nogil": True, "fastmath": False}


def jit(func: F) -> F:
    """Compile ``func`` with :data:`JIT_OPTIONS` (lazily, at its first call)."""
    return numba.njit(**JIT_OPTIONS)(func)
