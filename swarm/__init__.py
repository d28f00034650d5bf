"""swarm: delay-aware distributed multi-robot motion planning (DA-ADMM)."""

__all__ = ["__version__"]
__version__ = "0.1.0"
