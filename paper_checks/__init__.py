"""Executable checks of the paper's claims, one file per claim; ``CLAIMS.md`` is the index."""
