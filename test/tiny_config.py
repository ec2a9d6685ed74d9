"""The tests' tiny mapping schedule (it lives in the lab, beside the diagnostics that use it)."""
from acesel_lab.tiny_schedule import TINY, TINY_FLAGS, tiny_preset  # noqa: F401
