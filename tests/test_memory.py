"""vm3ac_ref.memory: the estimate against allocated buffers and initialized networks."""

import numpy as np
import pytest

from vm3ac_ref import memory
from vm3ac_ref.algorithms import algorithm_for, resolve_config
from vm3ac_ref.batch import Dims
from vm3ac_ref.buffer import ReplayBuffer

DIMS = Dims(n_agents=3, obs_dim=18, act_dim=2, x_dim=30)  # cn3's


def test_buffer_bytes_is_the_allocated_buffer():
    for dtype in ("float64", "float32"):
        buf = ReplayBuffer(37, DIMS, dtype)
        assert memory.buffer_bytes(37, DIMS, dtype) == sum(a.nbytes for a in buf.arrays.values())


@pytest.mark.parametrize("algo", ["vm3ac", "ma-sac", "i-sac", "maddpg", "maven"])
def test_network_bytes_count_the_initialized_buffers(algo):
    config = resolve_config("cn3", algo, {"hidden": "16,8", "batch_size": 4})
    state = algorithm_for(config.algo).init_state(np.random.default_rng(0), DIMS, config.algo)
    optimized = sum(p.flat.nbytes for p in state.params.values())  # initialized for real
    expected = 4 * optimized + state.target.flat.nbytes  # params, grads, Adam m and v; target
    est = memory.memory_estimate(config, DIMS)
    assert est.networks == expected
    assert est.total == est.buffer + est.networks + est.batch


def test_check_memory_refuses_what_cannot_fit_naming_the_parts():
    config = resolve_config("cn3", "vm3ac", {"buffer_size": 10**9})
    est = memory.memory_estimate(config, DIMS)
    assert memory.check_memory(config, DIMS, available=est.total) == est
    with pytest.raises(ValueError, match=r"needs at least .* GiB: replay buffer \(buffer_size="):
        memory.check_memory(config, DIMS, available=est.total - 1)
    wide = resolve_config("cn3", "vm3ac", {"hidden": "1000000,1000000"})
    with pytest.raises(ValueError, match=r"networks \(hidden=\(1000000, 1000000\)\)"):
        memory.check_memory(wide, DIMS)  # about 10^13 parameters against this machine
    available, source = memory.available_memory()
    assert available is None or (available > 0 and source)
