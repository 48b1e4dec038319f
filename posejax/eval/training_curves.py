"""Training-curve figures from the metrics.jsonl a run logs: several runs'
curves side by side, one run's curves panel by panel, and the per-run
curves a sweep's results file links, each with the loss ratio that shows
the run did not diverge. They need only metrics.jsonl, so a run can be
drawn without its model, while it trains too.
"""

from __future__ import annotations

import json
import pathlib

from posejax.eval.plotting import FigureError, plt, save


def read_metrics(path) -> list[dict]:
  path = pathlib.Path(path)
  if not path.exists():
    raise FigureError(f"{path} does not exist")
  out = []
  for lineno, line in enumerate(path.read_text().splitlines(), start=1):
    if line.strip():
      try:
        out.append(json.loads(line))
      except json.JSONDecodeError as e:
        raise FigureError(f"{path}:{lineno}: not JSON: {e}") from None
  return out


def curves_figure(out, runs: dict, keys=("train/loss",
                                         "testA/median_position_m",
                                         "testA/median_rotation_deg")
                  ) -> pathlib.Path:
  """Training curves from metrics.jsonl: {label: [records]}, one panel a key."""
  present = [k for k in keys if any(k in r for recs in runs.values()
                                    for r in recs)]
  if not present:
    raise FigureError(f"none of {list(keys)} is logged in the runs given")
  fig, axes = plt.subplots(1, len(present), figsize=(5 * len(present), 4),
                           squeeze=False)
  for ax, key in zip(axes[0], present):
    for label, recs in runs.items():
      pts = [(r["step"], r[key]) for r in recs if key in r and "step" in r]
      if pts:
        s, v = zip(*pts)
        ax.plot(s, v, label=label)
    ax.set_xlabel("step")
    ax.set_title(key)
    if key.endswith("loss"):
      ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
  return save(fig, out)


# One run's curves, a panel each: (title, metric keys, log y).
RUN_PANELS = (
    ("loss by part", ("train/loss", "train/loss_main_position",
                      "train/loss_main_rotation", "train/loss_aux1",
                      "train/loss_aux2", "train/loss_main_anchor",
                      "train/loss_main_rotation_anchor"), True),
    ("main head |residual| per dimension", "train/abs_residual_", True),
    ("gradient norm", ("train/grad_norm",), True),
    ("learning rate", ("train/lr",), False),
    ("median position error (m)", ("train/median_position_m",
                                   "testB/median_position_m",
                                   "testA/median_position_m"), True),
    ("median rotation error (deg)", ("train/median_rotation_deg",
                                     "testB/median_rotation_deg",
                                     "testA/median_rotation_deg"), True),
)


def run_curves_figure(out, records: list[dict], title: str = ""
                      ) -> pathlib.Path:
  """One run's metrics.jsonl as six panels: the loss by part, the main
  head's residual per target dimension, the gradient norm, the learning
  rate, and the median errors on train batches, testB and testA by step."""
  if not records:
    raise FigureError("no logged rows to draw")
  fig, axes = plt.subplots(2, 3, figsize=(16, 8))
  for ax, (name, keys, log) in zip(axes.ravel(), RUN_PANELS):
    if isinstance(keys, str):  # a prefix: every key that starts with it
      keys = sorted({k for r in records for k in r if k.startswith(keys)})
    drawn = False
    for key in keys:
      pts = [(r["step"], r[key]) for r in records if key in r]
      if pts:
        s, v = zip(*pts)
        ax.plot(s, v, marker="." if len(pts) < 30 else None,
                label=key.split("/", 1)[0] + "/" + key.split("/", 1)[1]
                .replace("abs_residual_", "").replace("loss_", ""))
        drawn = True
    ax.set_title(name)
    ax.set_xlabel("step")
    if log and drawn:
      ax.set_yscale("log")
    ax.grid(alpha=0.3)
    if drawn:
      ax.legend(fontsize=7)
  if title:
    fig.suptitle(title)
  return save(fig, out)


def loss_ratio(records: list[dict]) -> float | None:
  """Max over first logged train loss (None: fewer than one): the number
  the divergence guard (config.max_loss_ratio) watches."""
  losses = [r["train/loss"] for r in records if "train/loss" in r]
  return max(losses) / losses[0] if losses and losses[0] > 0 else None


def sweep_curves(records, results_dir, name: str) -> list[str]:
  """Each sweep run's curves as `<results_dir>/<name>/curves_<run>.png`.

  Markdown lines linking them, each with the run's max / first logged
  loss, so a results file shows at a glance that no run diverged.
  """
  lines = ["", "Training curves per run (loss by part, gradient norm, "
           "learning rate, train/testB/testA medians by step; max / first "
           "logged loss):", ""]
  for r in records:
    path = pathlib.Path(r.get("workdir") or "-") / "metrics.jsonl"
    if not path.exists():
      continue
    rows = read_metrics(path)
    out = pathlib.Path(results_dir) / name / f"curves_{r['name']}.png"
    run_curves_figure(out, rows, title=r["name"])
    ratio = loss_ratio(rows)
    lines.append(f"- [{r['name']}]({name}/{out.name})"
                 + (f" (max / first loss {ratio:.2f})" if ratio else ""))
  return lines
