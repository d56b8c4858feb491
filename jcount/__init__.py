"""jcount: a pure-JAX rebuild of Pecyna, Cangelosi & Di Nuovo (2020), "A robot that counts
like a child"."""

__version__ = "0.1.0"


class JcountError(ValueError):
    """Bad input: a config field, an argument, a file. The message names the problem."""
