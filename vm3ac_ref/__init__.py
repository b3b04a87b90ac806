"""vm3ac-ref: a NumPy-only reference implementation of VM3-AC.

The paper: W. Kim, W. Jung, M. Cho, Y. Sung, "A Maximum Mutual Information
Framework for Multi-Agent Reinforcement Learning".  Floors, bottom to top
(README "Layout"; ``tests/test_floors.py`` reads them from the imports):

- the numerical floor ``nn``, ``optim``, ``distributions``, ``flat`` (no RL),
  and the leaves ``config``, ``records``, ``seeding``, ``io``;
- ``batch`` (``Dims``, ``Batch``, ``Noise``) and the environments ``envs``;
- ``networks``, ``buffer``; ``information``; ``losses``;
- ``update`` (the VM3-AC family: VM3-AC, MA-SAC, MA-AC, I-SAC, dim(z) = 0),
  ``maddpg``, ``maven``;
- ``algorithms`` (the registry, ``RunConfig``, ``resolve_config``);
- ``run``, ``evaluate``; ``train`` (Algorithm 1's loop); ``sweep``,
  ``report``, ``golden``; ``cli``.
"""

__version__ = "0.1.0"
