"""The command line, top of the house: one module per command; nothing in the package imports it."""
from .main import main

__all__ = ["main"]
