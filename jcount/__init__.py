"""jcount: a pure-JAX rebuild of Pecyna, Cangelosi & Di Nuovo (2020), "A robot that counts
like a child"."""
import os

__version__ = "0.1.0"

# XLA:CPU's YNNPACK fusions of reductions and single dots run this model's max pooling
# and small matmuls several times slower (measured, docs/design.md). XLA reads the flag
# when the CPU backend starts, so it is set on import, before any computation; a user's
# own setting of it wins.
_YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type=-reduce,-individual_dot"
if "xla_cpu_experimental_ynn_fusion_type" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _YNN_FLAG).strip()


class JcountError(ValueError):
    """Bad input: a config field, an argument, a file. The message names the problem."""
