"""vm3ac sweep --backend ray on a real local Ray (num_cpus=2): the same runs as the local pool.

Skipped only when ray is not installed (the optional extra: pip install -e ".[ray]").
"""

import io

import pytest

from tests.test_sweep import evals_without_time, spec_body, write_spec
from vm3ac_ref import sweep, sweep_spec

ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_and_local_backends_give_bitwise_equal_runs(tmp_path, local_ray):
    body = spec_body(algos=("vm3ac", "maddpg"), seeds=1)
    on_ray = write_spec(tmp_path / "ray", body)
    on_pool = write_spec(tmp_path / "local", body)
    log = io.StringIO()
    assert sweep.run_sweep(on_ray, backend="ray", stream=log) == 0, log.getvalue()
    assert log.getvalue().count("done (started, 200 steps)") == 2
    assert sweep.run_sweep(on_pool, jobs=2, stream=io.StringIO()) == 0
    runs = zip(sweep_spec.load_spec(on_ray).runs, sweep_spec.load_spec(on_pool).runs, strict=True)
    for a, b in runs:
        assert evals_without_time(a.out) == evals_without_time(b.out)
        assert (a.out / "config.json").read_text() == (b.out / "config.json").read_text()
    log = io.StringIO()
    assert sweep.run_sweep(on_ray, backend="ray", stream=log) == 0
    assert "2 complete" in log.getvalue()  # skipped without starting a task
