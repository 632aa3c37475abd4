"""blockrl.metrics."""
