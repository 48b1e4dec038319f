"""Shared fixtures: the real captures in ../shared/data (never copied here)."""

import os
import pathlib

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture
def shared_data() -> pathlib.Path:
  """../shared/data, or a skip with the reason when this clone has none."""
  if not (SHARED_DATA / "README.md").exists():
    pytest.skip(f"real captures not found at {SHARED_DATA} (a fresh clone "
                "has no ../shared/data; see its README)")
  return SHARED_DATA
