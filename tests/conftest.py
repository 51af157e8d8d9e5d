"""Test configuration: float64 everywhere (jaxdem enables x64 on import too)."""
import jax

jax.config.update("jax_enable_x64", True)
