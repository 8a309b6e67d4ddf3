"""midas: Minimal-Data Adaptation Strategy (MiDAS) for generalist robot policies."""

__version__ = "0.1.0"
