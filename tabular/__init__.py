"""Exact modified policy iteration on finite Markov games (no sampling, no networks).

Verifies the paper's Lemma 1 (variational policy evaluation) and Lemma 2
(variational policy improvement) numerically; see ../shared/docs/math_notes.md
Section 3 for the specification followed here.
"""
