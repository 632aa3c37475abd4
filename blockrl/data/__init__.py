"""blockrl.data."""
