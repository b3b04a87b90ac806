"""Recording into a trace what an update, an environment step and an episode end used.

Nothing here computes a value of the algorithm: a gradient step is recorded
from its inputs, the state before and after, the gradients and the typed
record (:mod:`vm3ac_ref.records`) that the module's ``compute_gradients``
returned, read field by field (``RECORD_FIELDS``); an environment step from
the transition the loop stored and the acting noise it drew; MAVEN's
episode-end REINFORCE step from the loop's record of it (D-137, D-170..D-172,
D-188).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from vm3ac_ref.algorithms import algorithm_for
from vm3ac_ref.golden.catalogue import (
    FAMILIES,
    LATENT_STEP_EQUATIONS,
    REPLAY_KINDS,
    Family,
    param_doc,
)
from vm3ac_ref.golden.format import INT_DTYPE, Trace

# D-170: the trace family of each module of the registry (vm3ac_ref.algorithms).
MODULE_FAMILIES = {"vm3ac_ref.update": "vm3ac", "vm3ac_ref.maddpg": "maddpg"}
MODULE_FAMILIES["vm3ac_ref.maven"] = "maven"

# D-188: each recorded intermediate is a field of the step's record (dotted path).
_VM3AC_ACTOR = {
    "actor/mu": "actor.mu",
    "actor/log_std": "actor.log_std",
    "actor/u": "actor.u",
    "actor/actions": "actor.actions",
    "actor/log_pi": "actor.log_pi",
    "actor/q1": "actor.q1",
    "actor/q2": "actor.q2",
    "actor/qxi_mean": "actor.qxi_mean",  # the four MI kinds iff cfg.uses_mi
    "actor/log_q_b": "actor.lam",
    "actor/log_q_a": "actor.const.lam_a",
    "actor/mi": "actor.mi",
}
_SAC_CRITIC = {
    "value/v_hat": "v_hat",
    "value/v": "v",
    "loss/v": "loss_v",
    "critic/v_bar_next": "v_bar_next",
    "critic/q_hat": "q_hat",
    "critic/q": "q",
    "loss/q": "loss_q",
}
RECORD_FIELDS: dict[str, dict[str, str]] = {
    "vm3ac": _VM3AC_ACTOR | {"loss/actor": "loss_actor"} | _SAC_CRITIC,
    "maddpg": {
        "target/actions_next": "actions_next",
        "target/q_next": "q_next",
        "critic/y": "y",
        "critic/q": "q",
        "loss/q": "loss_q",
        "actor/pre": "pre",
        "actor/mu": "mu",
        "actor/q": "q_actor",
        "loss/actor": "loss_actor",
    },
    "maven": {
        "actor/z": "actor.z",
        "actor/mu": "actor.mu",
        "actor/log_std": "actor.log_std",
        "actor/u": "actor.u",
        "actor/actions": "actor.actions",
        "actor/log_pi": "actor.log_pi",
        "actor/q1": "actor.q1",
        "actor/q2": "actor.q2",
        "disc/log_probs": "actor.disc.log_probs",
        "disc/log_q": "actor.disc.log_q",
        "loss/actor": "loss_actor",
        "loss/mi": "loss_mi",  # a float64 scalar: stored in the trace dtype (exact, D-171)
    }
    | _SAC_CRITIC,
}


def family_for(cfg) -> Family:
    """The :class:`Family` of a configuration or algorithm name, via its registry module."""
    return FAMILIES[MODULE_FAMILIES[algorithm_for(cfg).module.__name__]]


def buffers(state) -> dict:
    """Every buffer of ``state``: the optimizers' (in their order), then ``target``."""
    return {**state.params, "target": state.target}


def add_params(trace: Trace, prefix: str, step, head: str, bufs: Mapping, family, sub="") -> None:
    """Every parameter tensor of ``bufs`` as ``<sub><head>/<buf>/<net>/<tensor>`` (D-138)."""
    equation = family.equations[head]
    for buf, flat in bufs.items():
        for name in flat.names():
            doc = param_doc(family, buf, name, f"parameters {head} the step", equation)
            trace.add(prefix, step, f"{sub}{head}/{buf}/{name}", flat[name], doc)


def add_adam(trace: Trace, prefix: str, step, head: str, state, family, optimizers, sub="") -> None:
    """Adam moments (per parameter tensor) and step counters of the ``optimizers``."""
    for k in optimizers:
        layout = state.params[k]
        for moment in ("m", "v"):
            moments = layout.with_flat(getattr(state.adam[k], moment))
            what = f"Adam {'first' if moment == 'm' else 'second'} moment {moment} {head} the step"
            for name in layout.names():
                doc = param_doc(family, k, name, what, family.equations["adam"])
                trace.add(prefix, step, f"{sub}{head}/adam_{moment}/{k}/{name}", moments[name], doc)
        doc = ((), f"Adam step counter t of the {k} optimizer", "D-04")
        trace.add(prefix, step, f"{sub}{head}/adam_t/{k}", np.int64(state.adam[k].t), doc)


def add_inputs(trace: Trace, prefix: str, step, batch, noise, family: Family) -> None:
    """The minibatch (every field) and the noise the step uses, in dataclass field order."""
    for f in dataclasses.fields(batch):
        kind = f"batch/{f.name}"
        trace.add(prefix, step, kind, getattr(batch, f.name), family.step_kinds[kind])
    for f in dataclasses.fields(noise):
        if f.name in family.noise_fields:
            kind = f"noise/{f.name}"
            trace.add(prefix, step, kind, getattr(noise, f.name), family.step_kinds[kind])


def _field(record, path: str):
    """The value at a dotted ``path`` of ``record`` (``actor.const.lam_a``)."""
    value = record
    for part in path.split("."):
        value = getattr(value, part)
    return value


def record_values(record, family: Family, cfg) -> dict[str, np.ndarray]:
    """Kind -> value of every intermediate of ``family`` in computation order, from ``record``.

    Read from the record as the step computed it (``RECORD_FIELDS``); the MI
    kinds of VM3-AC exist iff ``cfg.uses_mi``; a scalar loss is stored in the
    trace dtype (MAVEN's ``loss/mi``, a float of that dtype's mean: exact).
    """
    dt, out = np.dtype(cfg.dtype), {}
    for kind, path in RECORD_FIELDS[family.name].items():
        if kind not in family.step_kinds or (family.name == "vm3ac" and kind in _MI_KINDS
                                             and not cfg.uses_mi):  # fmt: skip
            continue
        value = _field(record, path)
        out[kind] = np.asarray(value, dtype=dt) if np.ndim(value) == 0 else value
    return out


_MI_KINDS = ("actor/qxi_mean", "actor/log_q_b", "actor/log_q_a", "actor/mi")


def trace_update(trace: Trace, prefix: str, step: int, before, batch, noise, update, cfg) -> None:
    """Append every tensor of one gradient step (docs/golden-format.md Sec. 4).

    ``update`` is ``(grads, record, after)``: what the module's
    ``compute_gradients`` returned on ``(before, batch, noise)`` and the state
    ``apply_gradients`` made of them.  Order (D-137, D-170, D-171): inputs,
    parameters and Adam state before, intermediates, gradients, Adam state
    after, parameters after.
    """
    grads, record, after = update
    family = family_for(cfg)
    add_inputs(trace, prefix, step, batch, noise, family)
    add_params(trace, prefix, step, "before", buffers(before), family)
    add_adam(trace, prefix, step, "before", before, family, before.params)
    for kind, value in record_values(record, family, cfg).items():
        trace.add(prefix, step, kind, value, family.step_kinds[kind])
    for k, g in grads.items():
        for name in g.names():
            doc = param_doc(family, k, name, "gradient", family.equations["grad"])
            trace.add(prefix, step, f"grad/{k}/{name}", g[name], doc)
    add_adam(trace, prefix, step, "after", after, family, after.params)
    add_params(trace, prefix, step, "after", buffers(after), family)


def add_replay(trace: Trace, prefix: str, step: int, indices, env_step: int) -> None:
    """``replay/indices`` (the minibatch's buffer slots) and ``replay/env_step`` (D-91)."""
    idx = np.asarray(indices).astype(INT_DTYPE)
    trace.add(prefix, step, "replay/indices", idx, REPLAY_KINDS["replay/indices"])
    trace.add(prefix, step, "replay/env_step", np.int64(env_step), REPLAY_KINDS["replay/env_step"])


def add_env_step(trace: Trace, t: int, drawn: Mapping, transition: Mapping, family) -> None:
    """Environment step ``t``: the reset seed and acting noise drawn, then the stored transition.

    ``drawn`` holds what the loop drew at this step (``reset_seed`` at an
    episode start, ``episode/latent``, ``explore/uniform`` or ``explore/z``
    and ``explore/eps``); kinds outside the family's ``env_kinds`` are not
    recorded.  ``transition`` holds ``x, obs, action, reward, x_next,
    obs_next, terminated, truncated`` as the replay buffer stored them.
    """
    prefix, kinds = f"env/{t}/", family.env_kinds
    for kind, value in drawn.items():
        if kind in kinds:
            trace.add(prefix, t, kind, value, kinds[kind])
    for kind in ("x", "obs", "action", "reward", "x_next", "obs_next", "terminated", "truncated"):
        value = transition[kind]
        value = np.int64(value) if kind == "truncated" else value
        trace.add(prefix, t, kind, value, kinds[kind])


def add_latent_step(trace: Trace, t: int, before, after, inputs: Mapping, step, cfg) -> None:
    """MAVEN's REINFORCE step at the episode end of environment step ``t`` (D-119, D-172).

    ``inputs``: ``x0``, ``latent``, ``return`` as ``on_episode_end`` formed
    them; ``step``: its record (``probs``, ``loss`` and the flat gradient of
    the ``latent`` buffer); ``before`` and ``after`` the states around it.
    """
    family = family_for(cfg)
    spec = dataclasses.replace(family, equations=LATENT_STEP_EQUATIONS)
    dt, kinds, prefix, sub = np.dtype(cfg.dtype), family.env_kinds, f"env/{t}/", "latent_step/"
    values = {"latent_step/x0": inputs["x0"], "latent_step/latent": np.int64(inputs["latent"])}
    values["latent_step/return"] = np.asarray(inputs["return"], dtype=dt)
    for kind, value in values.items():
        trace.add(prefix, t, kind, value, kinds[kind])
    add_params(trace, prefix, t, "before", {"latent": before.params["latent"]}, spec, sub)
    add_adam(trace, prefix, t, "before", before, spec, ("latent",), sub)
    trace.add(prefix, t, "latent_step/probs", step["probs"], kinds["latent_step/probs"])
    loss = np.asarray(step["loss"], dtype=dt)
    trace.add(prefix, t, "latent_step/loss", loss, kinds["latent_step/loss"])
    grads = step["grads"]
    for name in grads.names():  # layout order
        doc = param_doc(spec, "latent", name, "gradient", spec.equations["grad"])
        trace.add(prefix, t, f"{sub}grad/latent/{name}", grads[name], doc)
    add_adam(trace, prefix, t, "after", after, spec, ("latent",), sub)
    add_params(trace, prefix, t, "after", {"latent": after.params["latent"]}, spec, sub)
