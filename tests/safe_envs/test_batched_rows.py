"""The batched hooks' whole-batch fast path (``BatchedSafeEnv._rows``: a slice instead of a gather when
every sub-env is concerned) hands out new arrays: no info entry or observation of a step shares memory
with the batch's state, the template's own arrays or another entry."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium", minversion="1.0")

from safe_envs.acc.vector import ACCVectorEnv
from shields import VectorCBFShield

N = 6


@pytest.mark.parametrize("kwargs", [{}, {"lead_profile": "random"}], ids=["constant", "random"])
@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
def test_fast_path_arrays_share_no_memory(kwargs, shielded):
    base = ACCVectorEnv(N, randomize_start=True, **kwargs)
    env = VectorCBFShield(base, record_time=False) if shielded else base
    env.reset(seed=list(range(100000, 100000 + N)))
    actions = np.full((N, 1), 0.3, dtype=np.float32)
    obs, rewards, term, trunc, infos = env.step(actions)
    obs2 = env.step(actions)[0]
    assert not (term | trunc).any()  # every sub-env stepped: the whole-batch path ran
    st = base.state
    owned = [st.x, st.v_lead, st.a_lead, st.a_lower]
    if st.lead is not None:
        owned += [st.lead.start, st.lead.end, st.lead.accel, st.lead.current]
    out = [v for v in infos.values() if isinstance(v, np.ndarray)] + [obs, obs2, rewards, term, trunc]
    for i, a in enumerate(out):
        for b in owned + out[i + 1 :]:
            assert not np.shares_memory(a, b)
    before = st.x.copy(), st.v_lead.copy(), st.a_lead.copy()
    for v in out:  # writing into what the step handed out leaves the batch's state alone
        if v.dtype != object:
            v[...] = 0
    np.testing.assert_array_equal(st.x, before[0])
    np.testing.assert_array_equal(st.v_lead, before[1])
    np.testing.assert_array_equal(st.a_lead, before[2])
    env.close()
