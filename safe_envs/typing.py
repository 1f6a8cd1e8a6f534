"""Array type aliases for the step's data, the same as :mod:`shields.typing` (re-exported from there,
so that envs and shields annotate ``x``, ``p`` and actions with one type).

* :data:`FloatArray` — float64 array: state estimates ``(n,)``, safety parameters ``(param_dim,)``,
  barrier values ``(n_barriers,)``, actions after conversion ``(m,)``; batched envs: leading ``N``;
* :data:`BoolArray`, :data:`IntArray` — flags and counters over a batch;
* :data:`ArrayLike` — inputs a function converts with ``np.asarray``.
"""

from __future__ import annotations

from shields.typing import ArrayLike, BoolArray, FloatArray, IntArray

__all__ = ["ArrayLike", "BoolArray", "FloatArray", "IntArray"]
