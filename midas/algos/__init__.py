"""Adaptation algorithms on top of a base policy: Stage I, Stage II (MiDAS) and the baselines, on one online loop."""
