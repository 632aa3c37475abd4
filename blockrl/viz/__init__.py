"""blockrl.viz."""
