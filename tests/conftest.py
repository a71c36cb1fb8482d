import jax

# Tests run in float64, as the CLI and notebooks do; the library itself never flips this.
jax.config.update("jax_enable_x64", True)
