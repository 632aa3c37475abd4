"""Hydra configs of the blockrl entry points (a package so Hydra finds `blockrl.conf` from console scripts)."""
