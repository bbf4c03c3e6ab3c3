"""jaxpto: real-time parallel trajectory optimisation in JAX (see README.md)."""
import jax

jax.config.update("jax_enable_x64", True)   # the weights span 1e3..1e9: float64 by default
