"""Array type aliases for the step's data (states, parameters, actions, constraint rows).

One definition for the whole project: :mod:`safe_envs.typing` re-exports these names, so an env and a
shield annotate the same ``x`` with the same type.

* :data:`FloatArray` — a float64 array of any shape: states ``x`` ``(n,)``, safety parameters ``p``
  ``(param_dim,)``, requested and applied actions ``(m,)`` after the shield's conversion, barrier values
  ``(n_barriers,)``, constraint rows ``A`` ``(n_barriers, m)`` and ``b``; batched: a leading ``N``.
* :data:`BoolArray`, :data:`IntArray` — per-sub-env flags and counters of the batched envs and shields.
* :data:`ArrayLike` — what a public function accepts where it converts with ``np.asarray`` (a list, a
  float32 action, a scalar).

Shapes and units are not part of the type; each function's docstring states them.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

__all__ = ["ArrayLike", "BoolArray", "FloatArray", "IntArray"]

FloatArray: TypeAlias = npt.NDArray[np.float64]
"""A float64 NumPy array (shape per docstring)."""

BoolArray: TypeAlias = npt.NDArray[np.bool_]
"""A boolean NumPy array (shape per docstring)."""

IntArray: TypeAlias = npt.NDArray[np.int64]
"""An int64 NumPy array (shape per docstring)."""

ArrayLike: TypeAlias = npt.ArrayLike
"""Anything ``np.asarray`` turns into an array (an input a function converts itself)."""
