"""Optional compiled helpers of the batched hot path (numba, the ``fast`` extra), each with a NumPy
fallback giving the same values.

* :func:`split_rows` — the blocks ``h``, ``A``, ``b`` of a batched native call's output ``(N, nout)`` as
  C-contiguous arrays in one pass. NumPy's views of such a block are strided with a short inner axis,
  and every later reduction or copy of them (finite tests, row norms, the QP's inputs) then costs ten
  times a contiguous one; numba copies the three blocks at memory speed. Without numba the views.
"""

from __future__ import annotations

import numpy as np

try:  # the optional compiler (extra "fast")
    import numba
except ImportError:  # pragma: no cover - exercised only without the extra
    numba = None  # type: ignore[assignment]

__all__ = ["HAVE_NUMBA", "split_rows"]

HAVE_NUMBA = numba is not None


def _split_kernel(out, nb, na, h, a, b):  # pragma: no cover - compiled
    for i in range(out.shape[0]):
        for j in range(nb):
            h[i, j] = out[i, j]
        for j in range(na):
            a[i, j] = out[i, nb + j]
        for j in range(out.shape[1] - nb - na):
            b[i, j] = out[i, nb + na + j]


_split = None if numba is None else numba.njit(cache=True, nogil=True)(_split_kernel)


def split_rows(out: np.ndarray, nb: int, na: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(out[:, :nb], out[:, nb:nb + na], out[:, nb + na:])`` of a float64 ``out (N, nout)``: new
    C-contiguous arrays with numba, views of ``out`` without it (the same values)."""
    if _split is None or out.dtype != np.float64 or out.ndim != 2:
        return out[:, :nb], out[:, nb : nb + na], out[:, nb + na :]
    n = out.shape[0]
    h, a, b = np.empty((n, nb)), np.empty((n, na)), np.empty((n, out.shape[1] - nb - na))
    _split(out, nb, na, h, a, b)
    return h, a, b
