"""Runs sweep points: each trains in its own `python -m posejax.train`
subprocess and is scored by `python -m posejax.evaluate`, and is skipped
when already done.

Training counts as done once it has exited 0 (`<workdir>/sweep.json`
records it), an evaluation once its `eval/<split>.json` is newer than that,
so an interrupted sweep or demo resumes where it stopped. A split named
`S+refine` is S scored with `evaluate --refine` (render and refine:
posejax.eval.refine). The sweep and demo commands and the experiments that
train their own points run them through here.
"""

from __future__ import annotations

import concurrent.futures
import json
import pathlib
import shlex
import subprocess
import sys
import time

from posejax import shards
from posejax.eval import evaluation


def _format_value(v) -> str:
  if isinstance(v, bool):
    return "true" if v else "false"
  return str(v)


def train_command(point: dict, workdir: pathlib.Path,
                  module: str = "posejax.train") -> list[str]:
  return ([sys.executable, "-m", module, "--config", point["config"],
           "--workdir", str(workdir)] +
          [f"--config.{k}={_format_value(v)}"
           for k, v in point["overrides"].items()])


REFINED = "+refine"  # "testC+refine": testC, with evaluate --refine


def eval_command(workdir: pathlib.Path, splits,
                 module: str = "posejax.evaluate") -> list[str]:
  """One process for the plain splits (loading and compiling the model
  costs more than scoring a test set); the `+refine` ones follow in a
  second, under --refine."""
  plain = [s for s in splits if not s.endswith(REFINED)]
  refined = [s[:-len(REFINED)] for s in splits if s.endswith(REFINED)]
  cmd = [sys.executable, "-m", module, "--workdir", str(workdir)]
  out = cmd + [a for s in plain for a in ("--split", s)] if plain else []
  if refined:
    out = out + ([";"] if out else []) + cmd + ["--refine"] + [
        a for s in refined for a in ("--split", s)]
  return out


def _commands(cmd: list[str]) -> list[list[str]]:
  """eval_command's list, split at its ";" into the processes it runs."""
  out = [[]]
  for a in cmd:
    if a == ";":
      out.append([])
    else:
      out[-1].append(a)
  return [c for c in out if c]


def shell(cmd) -> str:
  """The command as a user would type it (`python`, not the venv's path)."""
  cmd = ["python" if c == sys.executable else c for c in cmd]
  return " ".join(shlex.quote(c) for c in cmd)


def _run_logged(cmd, log: pathlib.Path | None, env=None) -> int:
  """Runs cmd with its output appended to `log`, or shown when log is None."""
  if log is None:
    print(f"$ {shell(cmd)}", flush=True)
    return subprocess.run(cmd, env=env, check=False).returncode
  with open(log, "a") as f:
    f.write(f"\n$ {shell(cmd)}\n")
    f.flush()
    return subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT,
                          env=env, check=False).returncode


def run_point(point: dict, root: pathlib.Path, train_module: str,
              eval_module: str, dry_run: bool = False,
              show_output: bool = False) -> dict:
  """Trains (unless done) and evaluates one point; returns its record."""
  workdir = root / point["name"]
  record = {"name": point["name"], "config": point["config"],
            "overrides": point["overrides"], "workdir": str(workdir),
            "train_command": shell(train_command(point, workdir,
                                                 train_module)),
            "eval_commands": [shell(c) for c in _commands(
                eval_command(workdir, point["eval"], eval_module))],
            "status": "ok", "eval": {}}
  if dry_run:
    record["status"] = "dry_run"
    return record
  workdir.mkdir(parents=True, exist_ok=True)
  marker = workdir / "sweep.json"
  log = None if show_output else workdir / "train.log"
  done = json.loads(marker.read_text()) if marker.exists() else None
  record["trained_now"] = False
  if done is None or done.get("train_command") != record["train_command"]:
    t0 = time.time()
    rc = _run_logged(train_command(point, workdir, train_module), log)
    if rc:
      record.update(status="train_failed", returncode=rc,
                    log=str(log or "(shown)"))
      return record
    done = {"train_command": record["train_command"],
            "train_s": time.time() - t0, "finished": time.time()}
    shards.write_json_atomic(marker, done)
    record["trained_now"] = True
  record["train_s"] = done.get("train_s")
  def out(split):
    if split.endswith(REFINED):
      return workdir / "eval" / (
          f"{evaluation.eval_name(split[:-len(REFINED)])}_refined.json")
    return workdir / "eval" / f"{evaluation.eval_name(split)}.json"
  pending = [s for s in point["eval"] if not out(s).exists() or
             out(s).stat().st_mtime < done["finished"]]
  for cmd in _commands(eval_command(workdir, pending, eval_module)):
    rc = _run_logged(cmd, log)
    if rc:
      record.update(status="eval_failed", returncode=rc,
                    log=str(log or "(shown)"))
      break
  for split in point["eval"]:
    if out(split).exists() and out(split).stat().st_mtime >= done["finished"]:
      record["eval"][split] = json.loads(out(split).read_text())
    elif record["status"] == "ok":
      record["status"] = "eval_failed"
  return record


def run_points(points, root, parallel: int = 1, train_module="posejax.train",
               eval_module="posejax.evaluate", dry_run=False) -> list[dict]:
  root = pathlib.Path(root)
  records = [None] * len(points)
  t0 = time.time()
  worked = 0  # points that trained now (skipped ones cost nothing)
  with concurrent.futures.ThreadPoolExecutor(max(1, parallel)) as pool:
    futures = {pool.submit(run_point, p, root, train_module, eval_module,
                           dry_run): i for i, p in enumerate(points)}
    for k, fut in enumerate(concurrent.futures.as_completed(futures), 1):
      i = futures[fut]
      records[i] = fut.result()
      r = records[i]
      worked += bool(r.get("trained_now"))
      print(f"[{k}/{len(points)}] {r['name']}: {r['status']}"
            + "".join(f"; {s} {e['median_position_m']:.3f} m "
                      f"{e['median_rotation_deg']:.2f} deg"
                      for s, e in r["eval"].items())
            + progress(k, len(points), worked, time.time() - t0, parallel),
            flush=True)
  return records


def progress(done: int, total: int, trained: int, elapsed_s: float,
             parallel: int = 1) -> str:
  """"; 3 done, 5 left, ETA 12 min": the points left at the mean time of
  those that trained in this invocation (a resumed sweep skips the rest)."""
  left = total - done
  text = f" | {done} done, {left} left"
  if left and trained:
    eta = elapsed_s / trained * left / max(1, min(parallel, left))
    text += f", ETA {eta / 60:.0f} min"
  return text
