"""Held-out coverage of the GP residual bound on a 2-state, 2-input problem: Gaussian β against conformal β.

Per seed: an :class:`~shields.learning.AffineGP` (one output, two inputs) fitted on ``--fit`` noisy
points of the smooth residual of :func:`two_input_problem`, a calibration set of ``--cal`` points and a
fresh test set of ``--test`` points (noise-free true residuals), all i.i.d. uniform. It prints, per
seed and over seeds, the test coverage of ``Δ ≥ μ − βσ`` at the Gaussian ``β = Φ⁻¹(1 − δ)`` and at
the split-conformal ``β`` of the calibration set (:func:`shields.learning.calibration.conformal_beta`)::

    python -m scripts.gp_calibration --seeds 30 --first-seed 0
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from shields.learning import AffineGP, ResidualDataset
from shields.learning.calibration import conformal_beta, coverage

__all__ = ["dataset", "run", "two_input_problem"]


def two_input_problem(
    rng: np.random.Generator, n: int, noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` i.i.d. points of ``Δ = φ0(x) + φ1(x) u1 + φ2(x) u2``, ``x ∈ [−2, 2]²``, ``u ∈ [−1, 1]²``:
    ``φ0 = sin(1.5 x1) cos(x2) + 0.3 x2``, ``φ1 = 1 + 0.5 tanh(x1 − x2)``,
    ``φ2 = 0.4 cos(2 x2) + 0.2 x1 x2``; targets with Gaussian noise of std ``noise``."""
    X = rng.uniform(-2, 2, (n, 2))
    U = rng.uniform(-1, 1, (n, 2))
    phi0 = np.sin(1.5 * X[:, 0]) * np.cos(X[:, 1]) + 0.3 * X[:, 1]
    phi1 = 1.0 + 0.5 * np.tanh(X[:, 0] - X[:, 1])
    phi2 = 0.4 * np.cos(2 * X[:, 1]) + 0.2 * X[:, 0] * X[:, 1]
    true = phi0 + phi1 * U[:, 0] + phi2 * U[:, 1]
    return X, U, true + noise * rng.normal(size=n)


def dataset(
    X: np.ndarray, U: np.ndarray, z: np.ndarray, episode: np.ndarray | None = None
) -> ResidualDataset:
    """A one-output :class:`ResidualDataset` of the points (no parameters, ``dt`` unused)."""
    n = len(X)
    zz = z.reshape(n, 1)
    ep = np.zeros(n, int) if episode is None else episode
    return ResidualDataset(X, np.zeros((n, 0)), U, zz, np.ones_like(zz, bool), zz, ep, ("b",), 0.01)


def run(seed: int, n_fit: int, n_cal: int, n_test: int, delta: float) -> dict[str, float]:
    """One seed: the test coverage at the Gaussian and the conformal ``β``."""
    from scipy.stats import norm

    rng = np.random.default_rng(seed)
    gp = AffineGP(1, 2, max_points=n_fit)
    gp.fit(dataset(*two_input_problem(rng, n_fit, noise=0.01)))
    cal, test = dataset(*two_input_problem(rng, n_cal)), dataset(*two_input_problem(rng, n_test))
    bg = float(norm.ppf(1 - delta))
    bc = conformal_beta(gp, cal, delta)
    return {
        "seed": seed,
        "gaussian_beta": bg,
        "coverage_gaussian": coverage(gp, test, bg).overall,
        "conformal_beta": bc,
        "coverage_conformal": coverage(gp, test, bc).overall,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--fit", type=int, default=200, help="GP training points")
    ap.add_argument("--cal", type=int, default=2000, help="calibration (held-out) points")
    ap.add_argument("--test", type=int, default=2000, help="fresh test points")
    ap.add_argument("--delta", type=float, default=0.01)
    ap.add_argument("--json", default="", help="write the rows and the summary here")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for s in range(a.first_seed, a.first_seed + a.seeds):
        r = run(s, a.fit, a.cal, a.test, a.delta)
        rows.append(r)
        print(
            f"seed {s}: Gaussian β {r['gaussian_beta']:.3f} → {r['coverage_gaussian']:.4f}; "
            f"conformal β {r['conformal_beta']:.3f} → {r['coverage_conformal']:.4f}",
            flush=True,
        )
    g = np.array([r["coverage_gaussian"] for r in rows])
    c = np.array([r["coverage_conformal"] for r in rows])
    k = math.ceil((a.cal + 1) * (1 - a.delta) - 1e-9)
    out = {
        "seeds": [a.first_seed, a.first_seed + a.seeds - 1],
        "delta": a.delta,
        "gaussian": {
            "mean": float(g.mean()),
            "min": float(g.min()),
            "below_1_minus_delta": int((g < 1 - a.delta).sum()),
        },
        "conformal": {
            "mean": float(c.mean()),
            "min": float(c.min()),
            "below_1_minus_delta": int((c < 1 - a.delta).sum()),
        },
        "conformal_expected": k / (a.cal + 1),
        "wall_s": time.perf_counter() - t0,
        "rows": rows,
    }
    print(
        f"{a.seeds} seeds, δ = {a.delta}: Gaussian mean {g.mean():.4f}, min {g.min():.4f}, "
        f"{out['gaussian']['below_1_minus_delta']} below 1 − δ; conformal mean {c.mean():.4f} "
        f"(expected {k / (a.cal + 1):.4f}), min {c.min():.4f}, {out['conformal']['below_1_minus_delta']} below 1 − δ"
    )
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
