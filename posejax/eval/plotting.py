"""What every posejax figure is drawn and saved with: headless pyplot, the
image format named by the file's suffix, and the error a figure raises.

The figure modules (`figures`, `curves`, `offpath`) and the experiment
files draw with `plotting.plt` and write with `plotting.save`, so pyplot
is set headless once, before anything imports it, and every figure file
appears whole or not at all.
"""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot

import matplotlib.pyplot as plt  # pylint: disable=g-import-not-at-top,wrong-import-position

from posejax import atomic  # pylint: disable=wrong-import-position


class FigureError(ValueError):
  """An input a figure cannot be drawn from."""


# The image format follows the name, so a curves.jpg is a JPEG (docs
# commit curves as JPEG, a third of the PNG's bytes).
FORMATS = {".png": "png", ".jpg": "jpeg", ".jpeg": "jpeg", ".svg": "svg",
           ".pdf": "pdf"}


def save(fig, out) -> pathlib.Path:
  """fig at out in the format its suffix names (FORMATS), written to a
  temporary name and renamed; closed."""
  out = pathlib.Path(out)
  try:
    fmt = FORMATS.get(out.suffix.lower())
    if fmt is None:
      raise FigureError(f"{out}: cannot tell the image format from "
                        f"{out.suffix or 'no suffix'!r}; name it "
                        f"{', '.join(FORMATS)}")
    with atomic.writing(out) as f:
      fig.savefig(f, format=fmt, dpi=110, bbox_inches="tight")
  finally:
    plt.close(fig)
  return out
