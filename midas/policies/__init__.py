"""Base policies behind one protocol (``BasePolicy``): the embedded generalist now, external VLAs later."""

from midas.policies.base import BasePolicy
from midas.policies.generalist import GeneralistConfig, GeneralistPolicy

__all__ = ["BasePolicy", "GeneralistConfig", "GeneralistPolicy"]
