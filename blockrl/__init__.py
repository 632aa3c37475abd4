"""blockrl: 3D block-slot representations and Block Transformer policies for compositional RL."""
from blockrl._runtime import configure as _configure

_configure()

__version__ = "0.1.0"
