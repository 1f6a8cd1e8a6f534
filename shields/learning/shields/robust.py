"""Comparison shields for learning under model mismatch: the worst-case robust CBF-QP over a box.

The nominal CBF-QP is :class:`~shields.CBFShield` itself; the true-model oracle is the same shield on a
safety model built with the plant's values (``CBFShield(env, safety_model=...)``). What remains is the
robust shield: the user declares which constants of the model are uncertain and a box for them. When the
highest-order condition ``ψ_r`` is *multilinear* in the declared coordinates — e.g. ``(1/m, f_i/m)`` of
a vehicle, or ``(1/m, s)`` for a mass and a friction scale ``s``: affine in each one when the others are
held — its minimum over the box sits at a vertex, so enforcing the condition of every vertex model
(``2^d`` linear rows per barrier) is the exact worst case. A box in ``m`` is a box in ``1/m``
(monotone), so the vertices can be given in the natural constants.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from shields.safety_model import SafetyModel
from shields.wrappers.single import CBFShield

__all__ = ["RobustCBFShield", "box_vertices", "vertex_models"]


def box_vertices(box: Mapping[str, tuple[float, float]]) -> list[dict[str, float]]:
    """The ``2^d`` vertices of a box ``{name: (low, high)}`` as dicts (a degenerate side counts once)."""
    names = list(box)
    sides = []
    for n in names:
        lo, hi = (float(v) for v in box[n])
        if not lo <= hi:
            raise ValueError(f"box[{n!r}] must be (low, high) with low <= high, got {box[n]!r}")
        sides.append((lo,) if lo == hi else (lo, hi))
    return [dict(zip(names, v, strict=True)) for v in itertools.product(*sides)]


def vertex_models(
    factory: Callable[..., SafetyModel], box: Mapping[str, tuple[float, float]]
) -> list[SafetyModel]:
    """``factory(**vertex)`` at every vertex of ``box``: the safety models whose rows the robust shield
    enforces together. Each must have the nominal model's inputs, states, parameters and barriers."""
    return [factory(**v) for v in box_vertices(box)]


class RobustCBFShield(CBFShield):
    """Worst-case robust CBF-QP: the rows of every vertex model, stacked (exact for multilinear ``ψ_r``).

    Args:
        env: the environment; its safety model is the nominal one (``info["shield_h"]`` stays on it).
        models: the vertex safety models (:func:`vertex_models`), same dimensions and barrier order as
            the env's.
        **kwargs: the options of :class:`~shields.CBFShield`.

    Assumption: the declared box contains the plant's constants and ``ψ_r`` is multilinear in the box
    coordinates; otherwise the vertex rows are not the worst case. With the rows of all vertices the QP
    may become infeasible sooner than the nominal one: it then relaxes (status ``relaxed``).
    """

    def __init__(self, env: gym.Env, models: Sequence[SafetyModel], **kwargs: Any) -> None:
        super().__init__(env, **kwargs)
        models = list(models)
        if not models:
            raise ValueError("models must hold at least one vertex safety model")
        sm = self.safety_model
        for k, vm in enumerate(models):
            if not isinstance(vm, SafetyModel):
                raise TypeError(f"models[{k}] must be a SafetyModel, got {type(vm).__name__}")
            dims = (vm.state_dim, vm.input_dim, vm.param_dim, vm.barrier_names)
            if dims != (sm.state_dim, sm.input_dim, sm.param_dim, sm.barrier_names):
                raise ValueError(
                    f"models[{k}] ({vm.name!r}) has (n, m, n_p, barriers) = {dims}, the env's model "
                    f"{(sm.state_dim, sm.input_dim, sm.param_dim, sm.barrier_names)}"
                )
        self.models = tuple(models)
        nb, m = sm.n_barriers, sm.input_dim
        self._slices = (slice(nb, nb + nb * m), slice(nb + nb * m, nb + nb * m + nb))

    def adjust_constraints(
        self, A: np.ndarray, b: np.ndarray, x: np.ndarray, p: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Replace the nominal rows by those of every vertex model (the ``margin`` option applies)."""
        m = self.safety_model.input_dim
        sa, sb = self._slices
        rows_A, rows_b = [], []
        for vm in self.models:
            out = vm.evaluate(x, p)
            Ak = out[sa].reshape(-1, m)
            rows_A.append(Ak)
            rows_b.append(self.core.with_margin(Ak, out[sb].copy()))
        return np.vstack(rows_A), np.concatenate(rows_b)
