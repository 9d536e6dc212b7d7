"""vln: a plugin-based experiment platform for instruction-following navigation agents."""

from vln.hookspecs import hookimpl

__all__ = ["hookimpl"]
__version__ = "0.1.0"
