"""shields.learning is cut by role; the former module paths re-export the moved modules."""

from __future__ import annotations

import importlib

import pytest

MOVED = {
    "shields.learning.gp": "shields.learning.models.gp",
    "shields.learning.mvgp": "shields.learning.models.mvgp",
    "shields.learning.switching": "shields.learning.models.switching_gp",
    "shields.learning.shield": "shields.learning.shields.gp",
    "shields.learning.vector": "shields.learning.shields.gp_vector",
    "shields.learning.switching_shield": "shields.learning.shields.switching",
    "shields.learning.baselines": "shields.learning.shields.robust",
    "shields.learning.data": "shields.learning.recording",
}


@pytest.mark.parametrize(("old", "new"), sorted(MOVED.items()))
def test_old_path_re_exports_every_public_name_of_the_new_module(old, new):
    old_mod, new_mod = importlib.import_module(old), importlib.import_module(new)
    assert list(old_mod.__all__) == list(new_mod.__all__)
    assert new_mod.__all__, new
    for name in new_mod.__all__:
        assert getattr(old_mod, name) is getattr(new_mod, name), (old, name)


def test_package_names_come_from_the_role_modules():
    import shields.learning as learning
    from shields.learning import models
    from shields.learning import shields as learning_shields

    assert learning.AffineGP is models.AffineGP
    assert learning.SwitchingResidualGP.__module__ == "shields.learning.models.switching_gp"
    assert learning.GPCBFShield is learning_shields.GPCBFShield
    assert learning.SwitchingGPShield.__module__ == "shields.learning.shields.switching"
    assert learning.ResidualRecorder.__module__ == "shields.learning.recording"
