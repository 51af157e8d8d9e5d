"""jaxdem: JAX-vectorised event-driven simulator of 2D elastic hard disks (Hunt 1997)."""
import jax as _jax

# float64 is the default dtype of a scene; float32 scenes cast explicitly.
_jax.config.update("jax_enable_x64", True)

from . import theory  # noqa: E402
from .scene import Scene, MAX_SOLID_FRACTION  # noqa: E402
from .engine import EngineState, ChunkTally, Status, init_state, run_chunk  # noqa: E402
from .ensemble import EnsembleResult, initial_ensemble, simulate  # noqa: E402
from .thermal import ThermalState  # noqa: E402
from . import fit  # noqa: E402

__all__ = [
    "Scene", "MAX_SOLID_FRACTION", "EngineState", "ChunkTally", "Status", "init_state",
    "run_chunk", "EnsembleResult", "initial_ensemble", "simulate", "ThermalState", "theory", "fit",
]
