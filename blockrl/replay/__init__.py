"""blockrl.replay."""
