"""The command line, top of the house: one module per command; nothing in the package imports it."""
from .main import console_main, main

__all__ = ["console_main", "main"]
