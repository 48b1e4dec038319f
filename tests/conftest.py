"""Shared fixtures: the real captures in ../shared/data (never copied here)."""

import os
import pathlib

import hypothesis
import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

# The property tests check values, not speed (timings live in benchmarks/):
# hypothesis' 200 ms deadline failed test_rotation_error_of_a_known_angle
# once (289 ms for one example, 0.7 ms on the retry) on 2 cores shared with
# a training sweep.
hypothesis.settings.register_profile("posejax", deadline=None)
hypothesis.settings.load_profile("posejax")

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> pathlib.Path:
  """../shared/data, or a skip with the reason when this clone has none."""
  if not (SHARED_DATA / "README.md").exists():
    pytest.skip(f"real captures not found at {SHARED_DATA} (a fresh clone "
                "has no ../shared/data; see its README)")
  return SHARED_DATA
