import os
import tempfile

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

# The CLI keeps compiled programs on disk; the suite's subprocesses share one cache of their
# own (never the user's), which also spares them recompiling the same small sweeps.
os.environ.setdefault("SMOJAX_CACHE_DIR", tempfile.mkdtemp(prefix="smojax-test-cache-"))
