"""vm3ac-ref: a NumPy-only reference implementation of VM3-AC.

The paper: W. Kim, W. Jung, M. Cho, Y. Sung, "A Maximum Mutual Information
Framework for Multi-Agent Reinforcement Learning".  Floors, bottom to top:
``nn``, ``optim``, ``distributions`` (no RL); ``networks``, ``losses`` (VM3-AC,
no environments); ``update``; ``train``; ``cli``.
"""

__version__ = "0.1.0"
