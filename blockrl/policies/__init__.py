"""blockrl.policies."""
