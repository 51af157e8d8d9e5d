"""jaxdem: JAX-vectorised event-driven simulator of 2D elastic hard disks (Hunt 1997)."""
import jax as _jax

# float64 is the default dtype of a scene; float32 scenes cast explicitly.
_jax.config.update("jax_enable_x64", True)

from . import theory  # noqa: E402
from .scene import Scene, MAX_SOLID_FRACTION  # noqa: E402
from .engine import EngineState, ChunkTally, Status, init_state, run_chunk  # noqa: E402
