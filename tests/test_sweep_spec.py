"""vm3ac sweep: a spec is checked whole before any work (issue 24 items 4-8).

Every bad spec is one line ``vm3ac sweep: error: <file>: ...`` with exit status 2,
naming the group, key and value (or the run), and nothing is created under the
root; ``--dry-run`` refuses exactly what a run's ``vm3ac train`` would refuse,
because it calls the same functions (``run.run_config_from_args``, the child's
environment factory and memory check).  Before issue 24 these specs gave
tracebacks with exit status 1, plans that every child then refused, a selection
of nothing with exit 0, or an expansion that ran out of memory.
"""

import time

import pytest

from tests.test_sweep import TINY_SET
from vm3ac_ref import cli, run, sweep, sweep_spec

BASE = 'root = "runs"\ntotal_steps = 200\nseeds = 1\nenvs = ["cn3"]\nalgos = ["vm3ac"]\n'
# Seconds within which a spec of 10^9 runs must be refused (counted, never built).
REFUSE_WITHIN = 2.0


def write(tmp_path, text: str):
    path = tmp_path / "spec.toml"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return path


def refused(tmp_path, capsys, text, *extra) -> str:
    """The one error line of ``vm3ac sweep SPEC --dry-run`` (asserting exit 2, nothing made)."""
    spec = write(tmp_path, text)
    assert cli.main(["sweep", str(spec), "--dry-run", *extra]) == cli.EXIT_CONFIG
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("vm3ac sweep: error: "), lines[0]
    assert not (tmp_path / "runs").exists()
    return lines[0]


# ------------------------------------------------------------- item 5: types
@pytest.mark.parametrize(
    ("text", "named"),
    [
        (BASE.replace("200", '"400"'), "total_steps = '400': expected an integer >= 1"),
        (BASE.replace("200", "true"), "total_steps = True: expected an integer >= 1"),
        (BASE + "set = 5\n", "set = 5: expected a table of name = value"),
        (BASE + "grid = [1, 2]\n", "grid = [1, 2]: expected a table of name = [values]"),
        (BASE + "env_set = 'x'\n", "env_set = 'x': expected a table"),
        (BASE + "group = 5\n", "group = 5: expected [[group]] tables"),
        (BASE + "[grid]\nbeta = []\n", "grid.beta = []: expected at least one value"),
        (BASE + "[set]\nhidden = { a = 1 }\n", "set.hidden = {'a': 1}: expected a number"),
        (BASE + "[set]\nlr = 1979-05-27\n", "set.lr = datetime.date(1979, 5, 27)"),
        (BASE.replace("seeds = 1", 'seeds = "3"'), "seeds = '3': expected an integer >= 1"),
        (BASE.replace("seeds = 1", "seeds = [0.5]"), "seeds = [0.5]: expected a count"),
        (BASE.replace('envs = ["cn3"]', "envs = 5"), "envs = 5: expected a name or a list"),
        (BASE.replace('root = "runs"', "root = 5"), "'root' (the directory of the runs"),
        (BASE + '[[group]]\ntotal_steps = "9"\n', "group 0: total_steps = '9'"),
        (BASE + "[[group]]\nseeds = 0\n", "group 0: seeds = 0: expected a count >= 1"),
        (b'root = "\xff"\n', "not UTF-8 text"),
        (BASE + "total_steps = 3\n", "not valid TOML"),
    ],
)
def test_a_malformed_spec_is_one_line_naming_file_key_and_value(tmp_path, capsys, text, named):
    line = refused(tmp_path, capsys, text)
    assert f"{tmp_path / 'spec.toml'}: " in line and named in line, line


# ---------------------------------------------- item 4: the checks of a child
def child_error(capsys, argv) -> str:
    """The error line of ``vm3ac train ARGV`` (exit 2), without its ``vm3ac train:`` prefix."""
    assert cli.main(argv) == cli.EXIT_CONFIG
    line = capsys.readouterr().err.strip()
    assert len(line.splitlines()) == 1
    return line.removeprefix("vm3ac train: error: ")


@pytest.mark.parametrize(
    ("spec_part", "train_part"),
    [
        ('envs = ["no-such-env"]', ["--env", "no-such-env"]),
        ('[env_set]\ncolour = "red"', ["--env-set", "colour=red"]),
        ("[env_set]\nn_agents = 2.5", ["--env-set", "n_agents=2.5"]),
        ("[grid]\nbuffer_size = [100000000000]", ["--set", "buffer_size=100000000000"]),
        ("[grid]\ntau = [2.0]", ["--set", "tau=2.0"]),
    ],
)
def test_the_dry_run_refuses_with_the_childs_own_message(tmp_path, capsys, spec_part, train_part):
    """What a run's vm3ac train refuses, the dry run refuses first, in the same words."""
    base = BASE.replace("total_steps = 200", "total_steps = 5000")  # one eval_every
    if spec_part.startswith("envs"):
        text = base.replace('envs = ["cn3"]', spec_part)
    else:
        text = base + spec_part + "\n"
    line = refused(tmp_path, capsys, text)
    argv = ["train", "--env", "cn3", "--algo", "vm3ac", "--seed", "0", "--steps", "5000"]
    argv += ["--out", str(tmp_path / "direct"), "--quiet"]
    if train_part[0] == "--env":
        argv[2] = train_part[1]
    else:
        argv += train_part
    message = child_error(capsys, argv)
    assert line.endswith(message), (line, message)
    assert not (tmp_path / "direct").exists()


def test_the_sweep_and_vm3ac_train_resolve_a_run_with_one_function():
    assert sweep_spec.run_config_from_args is run.run_config_from_args
    assert cli.run_config_from_args is run.run_config_from_args


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        ('[set]\nalgo = "maddpg"\n', "[set] algo: 'algo' is set by the spec's own keys"),
        ('[set]\n"algo.algo" = "maddpg"\n', "[set] algo.algo: 'algo' is set by the spec's own"),
        ('[set]\n"train.env" = "pp2"\n', "[set] train.env: 'env' is set by the spec's own keys"),
        ('[grid]\n"train.seed" = [4]\n', "[grid] train.seed: 'seed' is set by the spec's own"),
    ],
)
def test_a_field_the_spec_names_itself_is_refused(tmp_path, capsys, extra, named):
    """Before, set.algo = "maddpg" planned a run named cn3/vm3ac/s0 configured as MADDPG."""
    assert named in refused(tmp_path, capsys, BASE + extra)


def test_run_directories_stay_inside_the_root(tmp_path, capsys):
    line = refused(tmp_path, capsys, BASE.replace('envs = ["cn3"]', 'envs = [".."]'))
    assert "run '../vm3ac/s0': its directory would not be inside root" in line
    assert not (tmp_path / "vm3ac").exists()


# -------------------------------------------------- item 6: one field, one name
@pytest.mark.parametrize(
    ("extra", "named"),
    [
        ("[set]\nlr = 0.1\n[grid]\nlr = [0.2]\n", "[set] lr and [grid] lr name one field (lr)"),
        ('[set]\nlr = 0.1\n"algo.lr" = 0.2\n', "[set] lr and [set] algo.lr name one field"),
        (
            '[set]\nlr = 0.1\n[grid]\n"algo.lr" = [0.2]\n',
            "[set] lr and [grid] algo.lr name one field (lr)",
        ),
        (
            '[env_set]\nmax_cycles = 5\n[grid]\n"env.max_cycles" = [6]\n',
            "[grid] env.max_cycles and [env_set] max_cycles name one field (max_cycles)",
        ),
        (
            '[set]\nlr = 0.1\n[[group]]\nset = { "algo.lr" = 0.2 }\n',
            "group 0: [set] lr and [set] algo.lr name one field (lr)",
        ),
    ],
)
def test_one_field_under_two_names_is_refused(tmp_path, capsys, extra, named):
    """Before, the last of the two silently won."""
    assert named in refused(tmp_path, capsys, BASE + extra)


def test_a_group_may_override_a_top_level_key_under_its_own_name(tmp_path):
    text = BASE + TINY_SET + '[[group]]\nset = { eval_every = 50 }\n[[group]]\nalgos = ["ma-sac"]\n'
    runs = sweep_spec.load_spec(write(tmp_path, text)).runs
    assert [r.config["train"]["eval_every"] for r in runs] == [50, 100]


# --------------------------------------------- item 7: a selection of nothing
def test_a_selection_of_nothing_is_an_error(tmp_path, capsys):
    text = BASE + TINY_SET
    line = refused(tmp_path, capsys, text, "--only", "cn3/vm3ax/*")
    assert "--only 'cn3/vm3ax/*' matches none of the 1 runs" in line
    line = refused(tmp_path, capsys, text, "--only", "cn3/*", "pp9/*")  # one pattern is a typo
    assert "--only 'pp9/*' matches none" in line
    line = refused(tmp_path, capsys, BASE.replace('envs = ["cn3"]', "envs = []"))
    assert "envs = []: expected a name or a list of at least one environment name" in line
    line = refused(tmp_path, capsys, BASE.replace('algos = ["vm3ac"]', "algos = []"))
    assert "algos = []: expected a name or a list of at least one algorithm name" in line
    line = refused(tmp_path, capsys, BASE.replace("seeds = 1", "seeds = []"))
    assert "seeds = []: expected a count >= 1 or a non-empty list" in line


# ---------------------------------------------------- item 8: bounded expansion
def test_expansion_is_bounded_before_anything_is_built(tmp_path, capsys):
    t0 = time.monotonic()
    line = refused(tmp_path, capsys, BASE.replace("seeds = 1", "seeds = 1000000000"))
    assert time.monotonic() - t0 < REFUSE_WITHIN
    assert (
        "expands to 1000000000 runs (1 envs x 1 algos x 1 grid points x 1000000000 seeds)" in line
    )
    assert f"at most {sweep_spec.MAX_RUNS} runs in one sweep" in line
    values = ", ".join(str(i) for i in range(1000))
    grid = f"[grid]\nbatch_size = [{values}]\nupdates_per_block = [{values}]\n"
    t0 = time.monotonic()
    line = refused(tmp_path, capsys, BASE + grid)
    assert time.monotonic() - t0 < REFUSE_WITHIN
    assert "expands to 1000000 runs (1 envs x 1 algos x 1000000 grid points x 1 seeds)" in line
    assert "buffer_size" not in line


def test_out_of_memory_in_a_sweep_does_not_advise_training_sizes(tmp_path, capsys, monkeypatch):
    def no_memory(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(sweep, "load_spec", no_memory)
    line = refused(tmp_path, capsys, BASE)
    assert line == "vm3ac sweep: error: out of memory"
