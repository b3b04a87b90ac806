"""Unit and property tests; a package so that ``from tests.gradcheck import ...`` works."""
