"""jcount: a pure-JAX rebuild of Pecyna, Cangelosi & Di Nuovo (2020), "A robot that counts
like a child".

Importing it changes no process-wide setting; ``jcount.configure()`` applies the XLA
flags, the CPU device count and the threefry lowering its programs are measured with
(``jcount/platform.py``). The CLI, the notebooks and the tests call it first."""
from jcount.platform import configure

__version__ = "0.1.0"

__all__ = ["JcountError", "configure"]


class JcountError(ValueError):
    """Bad input: a config field, an argument, a file. The message names the problem."""
