"""The embedded generalist base policy (config and model side by side, LeRobot-style)."""

from midas.policies.generalist.model import GeneralistConfig, GeneralistPolicy

__all__ = ["GeneralistConfig", "GeneralistPolicy"]
