"""The run's metrics log: W/metrics.jsonl, one JSON object per logged step
(names `split/name_unit`), mirrored to TensorBoard events in W/tb/.

On resume the lines logged after the checkpoint are dropped, so the log
reads as one run that was never stopped.
"""

from __future__ import annotations

import json
import pathlib
import sys

from posejax import atomic


class MetricsError(ValueError):
  """A metrics.jsonl line that was complete when written but does not
  parse now; names the file and line."""


class MetricsLog:
  """metrics.jsonl plus TensorBoard events; process 0 only."""

  def __init__(self, workdir: pathlib.Path, resume_step: int, enabled: bool):
    self.enabled = enabled
    self.path = workdir / "metrics.jsonl"
    self.writer = None
    if not enabled:
      return
    if self.path.exists():  # drop lines logged after the checkpoint we resume
      kept, torn = [], 0
      text = self.path.read_text()
      lines = text.splitlines()
      for lineno, line in enumerate(lines, start=1):
        try:
          row = json.loads(line) if line.strip() else None
        except json.JSONDecodeError as e:
          # Only a last line without its newline is a write cut short (a
          # kill, a full disk); a complete line that does not parse was
          # changed after it was written, and is not silently dropped.
          if lineno != len(lines) or text.endswith("\n"):
            raise MetricsError(f"{self.path}:{lineno}: not a metrics row "
                             f"({e}); it was complete when written (edited "
                             "or corrupt): fix or delete the line") from None
          row, torn = None, torn + 1
        if isinstance(row, dict) and row.get("step", resume_step + 1) <= \
            resume_step:
          kept.append(line)
      if torn:
        print(f"warning: {self.path}: dropped {torn} unreadable line(s) "
              "(a write cut short); the run resumes from its checkpoint",
              file=sys.stderr)
      atomic.write_text(self.path, "".join(l + "\n" for l in kept))
    from tensorboardX import SummaryWriter  # pylint: disable=g-import-not-at-top
    self.writer = SummaryWriter(str(workdir / "tb"))

  def write(self, step: int, metrics: dict) -> None:
    if not self.enabled:
      return
    row = {"step": int(step), **{k: (float(v) if not isinstance(v, int) else v)
                                 for k, v in metrics.items()}}
    with open(self.path, "a") as f:
      f.write(json.dumps(row) + "\n")
    for k, v in row.items():
      if k != "step":
        self.writer.add_scalar(k, v, step)
    self.writer.flush()

  def close(self):
    if self.writer is not None:
      self.writer.close()


def first_logged_loss(path: pathlib.Path, resume_step: int) -> float | None:
  """train/loss of metrics.jsonl's first row (kept up to resume_step), if any."""
  if resume_step <= 0 or not path.exists():
    return None
  for line in path.read_text().splitlines():
    try:
      row = json.loads(line)
    except json.JSONDecodeError:
      continue
    if "train/loss" in row and row["step"] <= resume_step:
      return float(row["train/loss"])
  return None
