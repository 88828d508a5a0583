"""Shared pytest configuration: deterministic hypothesis runs."""

from hypothesis import settings

# Derandomized (fixed-seed) property tests, few enough examples to stay fast.
settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None)
settings.load_profile("ci")
