"""Adaptation algorithms on top of a base policy: Stage I behaviour cloning now; Stage II and the baselines next."""
