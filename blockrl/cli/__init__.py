"""blockrl's command-line entry points: thin Hydra mains over the libraries (``blockrl.rl``, ``blockrl.data``...)."""
