"""The test suite; may import anything of the project (tests/test_house.py holds the
packages to their import rule)."""
