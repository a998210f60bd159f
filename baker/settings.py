"""Limits that the bake's settings and its integrators share (imports nothing: the CLI reads
them before numpy loads)."""

MAX_BOUNCES = 1024
"""The longest path a bake traces, and the most bounces radiosity adds. An unbounded bake
(``bounces=None``, the default) runs to it: Russian roulette continues a path with probability
at most 0.95 per vertex, so a path outlives it with probability below 0.95**1021 ~ 2e-23, and
the light it leaves out of a closed furnace of albedo 0.9 is 0.9**1025 ~ 1e-47 of the total
(`tests/test_pipeline.py::test_default_bake_is_unbounded`). Cycles' own maximum, so a
reference for an unbounded bake uses it too."""
