"""Unit tests of shields.mitigations on a probe double integrator (no particular env involved)."""

from __future__ import annotations

import numpy as np
import pytest

from shields import CBFShield, MitigatedCBFShield
from shields.mitigations import (
    DelayCompensation,
    DisturbanceObserver,
    InnovationGate,
    Mitigations,
    UncertaintyMargin,
)
from tests.conftest import K0, K1

DT = 0.02


def di(probe, **kwargs):
    """The probe double integrator ``ẍ = u(t − delay) + d``, wall at x = 1 (``tests/conftest.py``)."""
    return probe(2, 1.0, **kwargs)


def test_all_options_off_equals_cbf_shield(probe):
    rng = np.random.default_rng(0)
    acts = rng.uniform(-3, 5, size=(60, 1))
    a, b = CBFShield(di(probe)), MitigatedCBFShield(di(probe))
    a.reset(seed=0)
    b.reset(seed=0)
    for u in acts:
        ia, ib = a.step(u)[-1], b.step(u)[-1]
        np.testing.assert_allclose(ia["shield_applied"], ib["shield_applied"], atol=1e-12)
        np.testing.assert_allclose(ia["true_state"], ib["true_state"], atol=1e-12)


def test_delay_predictor_exact_on_double_integrator(probe):
    n = 7
    env = MitigatedCBFShield(di(probe, delay_steps=n, x0=(-3.0, 0.2)), [DelayCompensation(n * DT)])
    _, info = env.reset(seed=0)
    rng = np.random.default_rng(1)
    preds, trues = [], []
    for _ in range(60):
        _, _, _, _, info = env.step(rng.uniform(-1, 1, size=1))
        preds.append(info["shield_state"])  # state at which the command applied now starts to act
        trues.append(info["true_state"])
    # call j+1 starts from x_j; the inputs acting over the next n periods are all in the buffer, so
    # its prediction is exactly x_{j+n} = trues[j + n - 1]
    for j in range(len(preds) - n + 1):
        np.testing.assert_allclose(preds[j], trues[j + n - 1], atol=1e-12)
    assert not np.allclose(preds[5], trues[4], atol=1e-3)  # the prediction is not the current state


def test_disturbance_observer_converges_on_constant_wind(probe):
    d = 0.7
    env = MitigatedCBFShield(di(probe, disturbance=d, x0=(-20.0, 0.0)), [DisturbanceObserver(tau_s=0.3)])
    env.reset(seed=0)
    for _ in range(300):  # 6 s = 20 time constants
        _, _, _, _, info = env.step(np.array([0.1]))
    np.testing.assert_allclose(info["shield_dhat"], [d], atol=1e-3)
    # the constraint sees the disturbance as an input offset: b shrinks by A·d̂
    plain = CBFShield(di(probe, disturbance=d, x0=(0.5, 0.5)))
    dob = MitigatedCBFShield(di(probe, disturbance=d, x0=(0.5, 0.5)), [DisturbanceObserver()])
    plain.reset(seed=0)
    dob.reset(seed=0)
    dob.mitigations.dhat = np.array([d])
    ua = plain.filter_action(np.array([5.0]))[0]
    ub = dob.filter_action(np.array([5.0]))[0]
    np.testing.assert_allclose(ua - ub, [d], atol=1e-9)


def test_innovation_gate_rejects_a_jump(probe):
    gate = InnovationGate(meas_std=0.01, process_std=0.01, blend_tau_s=10.0)
    env = MitigatedCBFShield(di(probe, jump_at=20, jump=0.5, x0=(-3.0, 0.3)), [gate])
    env.reset(seed=0)
    errs, gated = [], []
    for _ in range(40):
        _, _, _, _, info = env.step(np.array([0.0]))
        errs.append(abs(info["shield_state"][0] - info["true_state"][0]) if "shield_state" in info else 0)
        gated.append(info["shield_gated"])
    # shield_state/gated in info describe the state used for the *next* step's filter
    assert not any(gated[:19])
    assert gated[20] and gated[30]
    assert max(errs[21:]) < 0.5 * 20 * DT / 10.0 + 1e-6  # folded in at rate 1/τ only
    assert abs(info["state_estimate"][0] - info["true_state"][0]) == pytest.approx(0.5)


def test_uncertainty_margin_matches_hand_derivation(probe):
    sig = np.array([0.05, 0.1])
    env = MitigatedCBFShield(di(probe, x0=(0.2, 0.3)), [UncertaintyMargin(beta=2.0, cov=sig**2)])
    env.reset(seed=0)
    _, info = env.filter_action(np.array([1.0]))
    # wall h = 1 − x: A = [1], b = K0 (1 − x) − K1 v, c = b − A u  →  ∇ₓc = [−K0, −K1]
    expected = 2.0 * np.sqrt((K0 * sig[0]) ** 2 + (K1 * sig[1]) ** 2)
    np.testing.assert_allclose(info["shield_margin"], [expected], rtol=1e-6)
    b = K0 * 0.8 - K1 * 0.3 - expected
    np.testing.assert_allclose(info["shield_applied"], [min(1.0, b)], atol=1e-7)
    bound = MitigatedCBFShield(di(probe, x0=(0.2, 0.3)), UncertaintyMargin(error_bound=[0.1, 0.0]))
    bound.reset(seed=0)
    np.testing.assert_allclose(
        bound.filter_action(np.array([1.0]))[1]["shield_margin"], [K0 * 0.1], rtol=1e-6
    )


def test_unclipped_demand_reports_the_box_free_solution(probe):
    # estimate past the wall and moving towards it: the ECBF asks for far more than the box
    shield = MitigatedCBFShield(di(probe, x0=(1.2, 2.0)))
    shield.reset(seed=0)
    u, info = shield.filter_action(np.array([0.0]))
    b = K0 * (1 - 1.2) - K1 * 2.0
    assert info["shield_unclipped_demand"] == pytest.approx(abs(b))
    assert info["shield_required"] == pytest.approx(abs(b))
    assert abs(u[0]) <= 5.0 + 1e-9 and info["shield_status"] == "relaxed"


def test_bad_arguments_raise(probe):
    with pytest.raises(ValueError, match="meas_std"):
        InnovationGate(None, 0.1)
    with pytest.raises(ValueError, match="beta"):
        UncertaintyMargin(beta=-1.0)
    with pytest.raises(ValueError, match="tau_s"):
        DisturbanceObserver(tau_s=float("nan"))
    with pytest.raises(ValueError, match="bound"):
        DisturbanceObserver(bound=0.0)
    with pytest.raises(ValueError, match="delay_s"):
        DelayCompensation(-0.1)
    with pytest.raises(ValueError, match="blend_tau_s"):
        InnovationGate(0.1, 0.1, blend_tau_s=0.0)
    with pytest.raises(ValueError, match="cov"):
        MitigatedCBFShield(di(probe), [UncertaintyMargin(cov=np.ones(3))])
    with pytest.raises(ValueError, match="two DisturbanceObserver"):
        MitigatedCBFShield(di(probe), [DisturbanceObserver(), DisturbanceObserver(tau_s=1.0)])
    with pytest.raises(TypeError, match="mitigations must hold"):
        MitigatedCBFShield(di(probe), [{"delay_s": 0.1}])
    with pytest.raises(TypeError, match="not_an_option"):
        MitigatedCBFShield(di(probe), not_an_option=1)


def test_flat_mitigation_keywords_warn_and_build_the_same_shield(probe):
    """The former flat keywords map onto the objects: same steps to 1e-12, one DeprecationWarning."""
    flat = {
        "uncertainty_margin": True,
        "beta": 2.0,
        "cov": [0.01, 0.02],
        "disturbance_observer": True,
        "dob_tau_s": 0.3,
        "dob_bound": 2.0,
        "delay_s": 2 * DT,
        "innovation_gate": True,
        "gate_meas_std": 0.01,
        "gate_process_std": 0.01,
        "gate_blend_tau_s": 10.0,
    }
    with pytest.warns(DeprecationWarning, match="DisturbanceObserver"):
        old = MitigatedCBFShield(di(probe, delay_steps=2, disturbance=0.3, x0=(-3.0, 0.2)), **flat)
    new = MitigatedCBFShield(
        di(probe, delay_steps=2, disturbance=0.3, x0=(-3.0, 0.2)),
        [
            UncertaintyMargin(beta=2.0, cov=[0.01, 0.02]),
            DisturbanceObserver(tau_s=0.3, bound=2.0),
            DelayCompensation(2 * DT),
            InnovationGate(0.01, 0.01, blend_tau_s=10.0),
        ],
    )
    assert [type(m) for m in old.mitigations.items] == [type(m) for m in new.mitigations.items]
    old.reset(seed=0)
    new.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(30):
        u = rng.uniform(-2, 3, size=1)
        io, inew = old.step(u)[-1], new.step(u)[-1]
        np.testing.assert_allclose(io["shield_applied"], inew["shield_applied"], atol=1e-12)
        np.testing.assert_allclose(io["shield_dhat"], inew["shield_dhat"], atol=1e-12)
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="beta"):
        MitigatedCBFShield(di(probe), beta=-1.0)  # checked even while (a) is off, as before
    with pytest.warns(DeprecationWarning), pytest.raises(ValueError, match="gate_meas_std"):
        Mitigations(CBFShield(di(probe)).core, innovation_gate=True, dt=DT)


def test_old_import_path_names_the_new_one_and_subclass_hook_run_after_the_mitigations(probe):
    import shields.mitigations as old

    with pytest.raises(AttributeError, match="from shields import MitigatedCBFShield"):
        old.MitigatedCBFShield  # the pre-0.2 path: gone, the error names the new one
    seen = []

    class Capped(MitigatedCBFShield):
        def adjust_constraints(self, A, b, x, p):
            seen.append(b.copy())
            return A, np.minimum(b, 0.25)  # an extra cap u ≤ 0.25 on the one row

    env = Capped(di(probe, disturbance=0.5, x0=(-3.0, 0.0)), [DisturbanceObserver()])
    env.reset(seed=0)
    env.mitigations.dhat = np.array([0.5])
    u, info = env.filter_action(np.array([3.0]))
    b = K0 * (1.0 + 3.0) - 0.5  # ECBF row at rest, shifted by A d̂ = 0.5
    np.testing.assert_allclose(seen[-1], [b])
    assert u[0] == pytest.approx(0.25) and info["shield_intervened"]
