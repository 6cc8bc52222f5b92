"""gainfield: closed-loop Drake simulation of autonomous implicit reconstruction."""

__version__ = "0.1.0"
