"""vm3ac_ref.algorithms and the per-algorithm configuration: dispatch, presets, hooks."""

import dataclasses
import json
from types import SimpleNamespace

import numpy as np
import pytest

from vm3ac_ref import algorithms as G
from vm3ac_ref import maddpg, maven, update
from vm3ac_ref.algorithms import ALGOS, RunConfig, config_class, resolve_config
from vm3ac_ref.config import (
    PAPER_PRESETS,
    VM3AC_ALGOS,
    MADDPGConfig,
    MAVENConfig,
    TrainConfig,
    VM3ACConfig,
)

# One non-default value per algorithm-specific field, for the JSON round trip.
SPECIFIC = {
    "vm3ac": {"z_dim": 3, "mi_coef": "bound"},
    "maddpg": {"explore_sigma": 0.3, "policy_reg": 0.01},
    "maven": {"n_categories": 4, "latent_policy": "learned"},
}


def test_the_registry_covers_every_algorithm_with_its_module_and_class():
    assert tuple(G.ALGORITHMS) == ALGOS
    expected = {a: (update, VM3ACConfig) for a in VM3AC_ALGOS}
    expected |= {"maddpg": (maddpg, MADDPGConfig), "maven": (maven, MAVENConfig)}
    for name, (module, kind) in expected.items():
        alg = G.algorithm_for(name)
        assert alg.name == name and alg.module is module and G.module_for(name) is module
        assert alg.config_class is kind and config_class(name) is kind
        assert alg.update_step is module.update_step and alg.policy_act is module.policy_act
        assert G.algorithm_for(resolve_config("cn3", name).algo) is alg


def test_dispatch_refuses_unknown_names_and_a_config_of_the_wrong_class():
    with pytest.raises(ValueError, match="algo: expected one of"):
        G.algorithm_for("qmix")
    with pytest.raises(ValueError, match="algo: expected one of"):
        config_class("qmix")
    impostor = SimpleNamespace(algo="maddpg")
    with pytest.raises(ValueError, match="configured by MADDPGConfig"):
        G.algorithm_for(impostor)
    with pytest.raises(ValueError, match=r"RunConfig\.algo"):
        RunConfig(algo=impostor)
    with pytest.raises(ValueError, match=r"VM3ACConfig\.algo"):
        VM3ACConfig(algo="maddpg")


@pytest.mark.parametrize("env", sorted(PAPER_PRESETS))
def test_presets_give_each_algorithm_only_the_fields_it_has(env):
    """D-141: VM3-AC beta and dim(z); MAVEN beta (the MA-SAC temperature); MADDPG neither."""
    preset = PAPER_PRESETS[env]
    vm3ac, mav, mad = (resolve_config(env, a).algo for a in ("vm3ac", "maven", "maddpg"))
    assert (vm3ac.beta, vm3ac.z_dim) == (preset["beta"], preset["z_dim"])
    assert mav.beta == preset["beta"] and mav.n_categories == MAVENConfig.n_categories
    assert mad == MADDPGConfig()


@pytest.mark.parametrize("algo", ALGOS)
def test_run_config_round_trips_through_json(algo):
    specific = SPECIFIC["vm3ac" if algo in VM3AC_ALGOS else algo]
    cfg = resolve_config("pp3", algo, {"hidden": "16,8", "seed": 5, **specific})
    back = RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and type(back.algo) is config_class(algo)
    assert back.algo.hidden == (16, 8)


def test_an_algo_override_selects_the_configuration_class():
    cfg = resolve_config("cn3", "vm3ac", {"algo": "maven", "n_categories": 3})
    assert isinstance(cfg.algo, MAVENConfig) and cfg.algo.n_categories == 3
    assert cfg.algo.beta == PAPER_PRESETS["cn3"]["beta"]


def test_override_names_are_unique_across_each_algorithm_and_the_training_loop():
    train = {f.name for f in dataclasses.fields(TrainConfig)}
    for algo in ALGOS:
        assert not {f.name for f in dataclasses.fields(config_class(algo))} & train, algo


# ------------------------------------------------------------------------ hooks
def test_default_hooks_draw_a_fresh_gaussian_per_step_and_nothing_per_episode():
    cfg, alg = VM3ACConfig(z_dim=3), G.algorithm_for("vm3ac")
    rng, twin = np.random.default_rng(4), np.random.default_rng(4)
    assert alg.episode_latent(rng, {}, np.zeros(2), cfg, None) == G.NO_LATENT
    assert rng.bit_generator.state == twin.bit_generator.state  # nothing drawn
    for _ in range(3):
        assert np.array_equal(alg.step_latent(rng, G.NO_LATENT, cfg), twin.standard_normal((1, 3)))
    batch = object()
    assert alg.with_latent(batch, np.zeros(4, dtype=np.int64)) is batch
    assert alg.on_episode_end("state", None, G.NO_LATENT, 0.0, cfg, None) == ("state", {})
    assert [alg.exec_z_mode(m) for m in ("zero", "independent")] == ["zero", "independent"]
    assert not alg.deterministic_policy


def test_maddpg_steps_draw_no_latent_and_its_policy_is_deterministic():
    cfg, alg = MADDPGConfig(), G.algorithm_for("maddpg")
    rng, twin = np.random.default_rng(4), np.random.default_rng(4)
    assert alg.step_latent(rng, G.NO_LATENT, cfg).shape == (1, 0)
    assert rng.bit_generator.state == twin.bit_generator.state
    assert alg.deterministic_policy


def test_maven_steps_feed_the_episode_one_hot_and_draw_nothing():
    cfg, alg = MAVENConfig(n_categories=3), G.algorithm_for("maven")
    rng, twin = np.random.default_rng(4), np.random.default_rng(4)
    for k in range(3):
        assert np.array_equal(alg.step_latent(rng, k, cfg), np.eye(3)[[k]])
    assert rng.bit_generator.state == twin.bit_generator.state
    with pytest.raises(ValueError, match="latent"):
        alg.step_latent(rng, G.NO_LATENT, cfg)  # no episode latent drawn: a clear error
    assert alg.with_latent is maven.with_latent and alg.on_episode_end is maven.on_episode_end
    assert [alg.exec_z_mode(m) for m in ("zero", "shared_seed", "independent")] == [
        "shared_seed",
        "shared_seed",
        "independent",
    ]
