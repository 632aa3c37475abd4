"""blockrl.encoders."""
