"""vm3ac_ref.config: the one validator, exact integers, the training dtype; their CLI symptoms.

Evidence used: every float field of every configuration class, found from the
dataclass fields, is given nan, inf and -inf and must be refused by name at
construction (issue 13 item 9); an integer one above 2^53, which a float
cannot hold, must survive ``--set`` into ``config.json`` exactly (item 10);
a field given by both a flag and ``--set`` is refused (item 10); and
``vm3ac train`` records float32 while the library default stays float64
(D-175).  The CLI tests run ``cli.main`` in-process and read what it wrote.
"""

from __future__ import annotations

import dataclasses
import re

import pytest

from vm3ac_ref import cli
from vm3ac_ref.algorithms import ALGOS, resolve_config
from vm3ac_ref.config import (
    MADDPGConfig,
    MAVENConfig,
    TrainConfig,
    VM3ACConfig,
    build_config,
)
from vm3ac_ref.io import read_json

PRODUCT = "tests.product_game:parallel_env"
TINY_SETS = ["--set", "hidden=8", "batch_size=8", "warmup_steps=10", "eval_every=20"]
BEYOND_FLOAT = 2**53 + 1  # 9007199254740993: float(BEYOND_FLOAT) == 2**53
ALGO_CLASSES = (VM3ACConfig, MADDPGConfig, MAVENConfig)
FLOAT_FIELDS = [
    (kind, f.name)
    for kind in (*ALGO_CLASSES, TrainConfig)
    for f in dataclasses.fields(kind)
    if f.type == "float"
]


def train_args(out, *extra, algo="ma-sac", steps=20):
    return ["train", "--env", PRODUCT, "--algo", algo, "--steps", str(steps), "--out", str(out),
            *TINY_SETS, *extra, "--quiet"]  # fmt: skip


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err and "\n" not in err, err
    return err


# ---------------------------------------------------------------- finiteness
def test_every_algorithm_has_float_fields_to_check():
    names = {(k.__name__, n) for k, n in FLOAT_FIELDS}
    for expected in [("VM3ACConfig", "lr"), ("VM3ACConfig", "beta"), ("VM3ACConfig", "sigma_q")]:
        assert expected in names
    assert ("VM3ACConfig", "log_std_min") in names and ("MADDPGConfig", "explore_sigma") in names
    assert ("MAVENConfig", "latent_entropy") in names and ("MAVENConfig", "log_std_max") in names


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
@pytest.mark.parametrize(("kind", "name"), FLOAT_FIELDS, ids=lambda v: getattr(v, "__name__", v))
def test_every_float_field_refuses_non_finite_values_at_construction(kind, name, bad):
    pattern = rf"{kind.__name__}\.{name}: expected a finite number, got {re.escape(repr(bad))}"
    with pytest.raises(ValueError, match=pattern):
        kind(**{name: bad})


@pytest.mark.parametrize(
    ("kind", "values", "match"),
    [
        (VM3ACConfig, {"z_dim": 8.0}, r"VM3ACConfig\.z_dim: expected an int, got float 8\.0"),
        (VM3ACConfig, {"batch_size": True}, r"VM3ACConfig\.batch_size: expected an int"),
        (MAVENConfig, {"lr": "3e-4"}, r"MAVENConfig\.lr: expected a number, got str"),
        (MADDPGConfig, {"hidden": (8.5,)}, r"MADDPGConfig\.hidden: expected a tuple of ints"),
        (TrainConfig, {"seed": 1.0}, r"TrainConfig\.seed: expected an int, got float"),
    ],
)
def test_fields_must_have_their_declared_type(kind, values, match):
    with pytest.raises(ValueError, match=match):
        kind(**values)


@pytest.mark.parametrize(
    ("algo", "pair", "field"),
    [
        ("vm3ac", "lr=nan", "VM3ACConfig.lr"),
        ("vm3ac", "beta=inf", "VM3ACConfig.beta"),
        ("vm3ac", "sigma_q=nan", "VM3ACConfig.sigma_q"),
        ("vm3ac", "log_std_min=-inf", "VM3ACConfig.log_std_min"),
        ("maddpg", "explore_sigma=nan", "MADDPGConfig.explore_sigma"),
        ("maven", "latent_entropy=inf", "MAVENConfig.latent_entropy"),
    ],
)
def test_train_with_a_non_finite_field_exits_2_with_one_line(tmp_path, capsys, algo, pair, field):
    out = tmp_path / "r"
    assert cli.main(train_args(out, "--set", pair, algo=algo)) == cli.EXIT_CONFIG
    err = one_line_error(capsys)
    assert err.startswith("vm3ac train: error: ") and f"{field}: expected a finite number" in err
    assert not out.exists()


# --------------------------------------------------------------- exact integers
@pytest.mark.parametrize(
    ("text", "value"),
    [(str(BEYOND_FLOAT), BEYOND_FLOAT), ("200000", 200_000), ("2e5", 200_000), ("3.0", 3)],
)
def test_integers_are_read_exactly(text, value):
    cfg = build_config(TrainConfig, {"seed": text})
    assert type(cfg.seed) is int and cfg.seed == value
    assert resolve_config("cn3", "vm3ac", {"seed": text}).train.seed == value


@pytest.mark.parametrize("text", ["2.5", "1e-3", "nan", "inf", "seven", "True"])
def test_a_non_integer_for_an_int_field_is_refused_by_name(text):
    with pytest.raises(ValueError, match=r"TrainConfig\.seed: cannot read"):
        build_config(TrainConfig, {"seed": text})


def test_a_seed_beyond_float_precision_is_recorded_exactly(tmp_path):
    out = tmp_path / "r"
    assert cli.main(train_args(out, "--set", f"seed={BEYOND_FLOAT}")) == 0
    doc = read_json(out / "config.json")
    assert doc["train"]["seed"] == BEYOND_FLOAT and doc["train"]["seed"] != float(BEYOND_FLOAT)


# ------------------------------------------------------ flags against --set
@pytest.mark.parametrize(
    ("pair", "flag"),
    [
        ("algo=maddpg", "--algo ma-sac"),
        ("algo.algo=maddpg", "--algo ma-sac"),
        ("total_steps=99", "--steps 20"),
        ("seed=4", "--seed 3"),
        ("train.seed=4", "--seed 3"),
        ("seed=3", "--seed 3"),
        ("env=cn3", f"--env {PRODUCT}"),
    ],
)
def test_a_field_given_by_a_flag_and_by_set_is_refused(tmp_path, capsys, pair, flag):
    out = tmp_path / "r"
    assert cli.main(train_args(out, "--seed", "3", "--set", pair)) == cli.EXIT_CONFIG
    err = one_line_error(capsys)
    assert f"--set '{pair}' conflicts with {flag}" in err
    assert not out.exists()


def test_set_alone_may_choose_the_algorithm_the_steps_and_the_seed(tmp_path):
    out = tmp_path / "r"
    args = ["train", "--env", PRODUCT, "--out", str(out), *TINY_SETS]
    args += ["--set", "algo=maddpg", "total_steps=20", "seed=6", "--quiet"]
    assert cli.main(args) == 0
    doc = read_json(out / "config.json")
    assert (doc["algo"]["algo"], doc["train"]["total_steps"], doc["train"]["seed"]) == (
        "maddpg",
        20,
        6,
    )


# ------------------------------------------------------------ training dtype
@pytest.mark.parametrize("algo", ALGOS)
def test_the_library_default_is_float64_and_a_training_resolution_float32(algo):
    assert resolve_config("cn3", algo).algo.dtype == "float64"
    assert resolve_config("cn3", algo, training=True).algo.dtype == "float32"
    explicit = resolve_config("cn3", algo, {"dtype": "float64"}, training=True)
    assert explicit.algo.dtype == "float64"


@pytest.mark.parametrize("algo", ["vm3ac", "maddpg", "maven"])
def test_vm3ac_train_defaults_to_float32_and_set_dtype_restores_float64(tmp_path, algo):
    assert cli.main(train_args(tmp_path / "a", algo=algo)) == 0
    assert read_json(tmp_path / "a" / "config.json")["algo"]["dtype"] == "float32"
    assert cli.main(train_args(tmp_path / "b", "--set", "dtype=float64", algo=algo)) == 0
    assert read_json(tmp_path / "b" / "config.json")["algo"]["dtype"] == "float64"
