"""A package outside blockrl with its own encoder: the fixture of tests/test_extension.py."""
