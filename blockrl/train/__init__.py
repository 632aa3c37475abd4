"""blockrl.train."""
