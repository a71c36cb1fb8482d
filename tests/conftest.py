import os
import tempfile

import jax

# Tests run in float64, as the CLI and notebooks do; the library itself never flips this.
jax.config.update("jax_enable_x64", True)

# The CLI's persistent compilation cache goes to a throw-away directory, never the user's.
os.environ["JAXTRACK_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxtrack-test-xla-")
