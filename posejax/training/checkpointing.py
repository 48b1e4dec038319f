"""Checkpoints of a run: orbax CheckpointManager under <workdir>/checkpoints.

Each step directory holds three items:
  params  the model variables (params and, for BN variants, batch_stats) as a
          plain nested dict: inference restores this item alone, no
          optimizer needed;
  train   the step counter, optimizer state and loss parameters, saved as a
          flat {index: leaf} dict so that optax's namedtuple / placeholder
          nodes never have to round-trip through orbax;
  data    {"next_batch": b}: the input stream is a function of the batch
          index (posejax.training.input_pipeline), so this is its whole state.

Save decisions use save_decision_policy (every N steps, plus forced saves
at the end and on a stop), retention uses preservation_policy LatestN; the
deprecated max_to_keep family is not used, and neither is BestN, which keeps
every checkpoint saved without metrics unless
keep_checkpoints_without_metrics=False (so with LatestN nothing would ever
be deleted). orbax writes each step to a temporary directory and renames it
when complete, so a run killed mid-save resumes from the last complete one.
A complete checkpoint whose files were damaged later (a truncated file, a
bad disk) is moved to <workdir>/corrupt_checkpoints by `quarantine`, and the
run resumes from the one before (posejax.train).
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from posejax import atomic

_POLICIES = ocp.checkpoint_managers


# Beside checkpoints/: one JSON per saved step, {relative path: [bytes,
# sha256]} of every file orbax wrote for it, recorded once the save is
# complete. orbax checks no data checksum on restore: a flipped byte in a
# parameter file restores as a wrong (or NaN) value without a word.
SUMS_DIR = "checkpoint_sums"


class CorruptCheckpoint(ValueError):
  """A checkpoint whose files differ from what was saved; names the file."""


class CheckpointSaveError(RuntimeError):
  """A checkpoint that could not be written (full disk, read-only)."""


def _file_sums(folder: pathlib.Path) -> dict[str, list]:
  out = {}
  for f in sorted(folder.rglob("*")):
    if f.is_file():
      h = hashlib.sha256()
      with open(f, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
          h.update(chunk)
      out[f.relative_to(folder).as_posix()] = [f.stat().st_size, h.hexdigest()]
  return out


class Checkpointer:

  def __init__(self, directory, every_steps: int = 0, keep: int = 3,
               read_only: bool = False):
    self.directory = pathlib.Path(directory).absolute()
    self.sums_dir = self.directory.parent / SUMS_DIR
    self._args = (every_steps, keep, read_only)
    self._pending: list[int] = []  # saved, not yet summed
    self.manager = self._open(every_steps, keep, read_only)

  def _open(self, every_steps, keep, read_only):
    save_policy = (_POLICIES.FixedIntervalPolicy(every_steps)
                   if every_steps > 0 else _POLICIES.SpecificStepsPolicy([]))
    options = ocp.CheckpointManagerOptions(
        save_decision_policy=save_policy,
        preservation_policy=_POLICIES.LatestN(max(1, keep)),
        cleanup_tmp_directories=not read_only,
        read_only=read_only,
        create=not read_only)
    return ocp.CheckpointManager(
        self.directory, options=options, item_names=("params", "train", "data"))

  def quarantine(self, step: int) -> pathlib.Path:
    """Moves an unreadable step out of the manager's sight; returns where."""
    self.manager.close()
    dest = self.directory.parent / "corrupt_checkpoints" / str(step)
    if dest.exists():
      shutil.rmtree(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(self.directory / str(step)), dest)
    (self.sums_dir / f"{step}.json").unlink(missing_ok=True)
    self.manager = self._open(*self._args)
    return dest

  def latest_step(self) -> int | None:
    return self.manager.latest_step()

  def all_steps(self) -> list[int]:
    return list(self.manager.all_steps())

  def save(self, step: int, variables, train_leaves, data_state: dict,
           force: bool = False) -> bool:
    """Saves step (False if the policy skips it, or it is saved already:
    the NaN stop re-saves the last good step, which a checkpoint every
    step has just written, and orbax raises StepAlreadyExistsError)."""
    if step in self.manager.all_steps():
      return False
    train = {str(i): leaf for i, leaf in enumerate(train_leaves)}
    if not self.manager.should_save(step) and not force:
      return False
    # A full disk made orbax's background writers print thousands of lines
    # of asyncio tracebacks while training went on: the space is checked
    # first, and the save is waited for, so a run stops at its first failed
    # save with one message.
    # .nbytes of a jax.Array is its global size, with no copy to the host
    # (which a multi-host array would not allow).
    need = sum(getattr(x, "nbytes", None) or np.asarray(x).nbytes
               for x in jax.tree.leaves((variables, train_leaves))) * 1.2
    need += 2**20
    self.directory.mkdir(parents=True, exist_ok=True)
    free = shutil.disk_usage(self.directory).free
    if free < need:
      raise CheckpointSaveError(
          f"{self.directory}: {free / 2**20:.1f} MB free, the checkpoint of "
          f"step {step} needs about {need / 2**20:.1f} MB; free some space "
          f"(the last saved step is {self.latest_step()})")
    try:
      saved = self.manager.save(
          step, force=force,
          args=ocp.args.Composite(params=ocp.args.StandardSave(variables),
                                  train=ocp.args.StandardSave(train),
                                  data=ocp.args.JsonSave(data_state)))
      self.manager.wait_until_finished()
    except Exception as e:  # pylint: disable=broad-except
      first = str(e).splitlines()[0][:300] if str(e) else type(e).__name__
      raise CheckpointSaveError(
          f"{self.directory}/{step}: cannot save ({first}); the last saved "
          f"step is {self.latest_step()}") from None
    if saved:
      self._pending.append(step)
      self._record_sums()  # complete: waited for above
    return saved

  def _record_sums(self) -> None:
    """Sums of the steps saved since the last call, once orbax finished."""
    if jax.process_index() != 0:
      return
    for step in self._pending:
      folder = self.directory / str(step)
      if folder.is_dir():
        atomic.write_text(self.sums_dir / f"{step}.json", json.dumps(
            atomic.with_checksum({"files": _file_sums(folder)})))
    self._pending = []
    kept = {str(s) for s in self.manager.all_steps()}
    if self.sums_dir.is_dir():
      for f in self.sums_dir.glob("*.json"):
        if f.stem not in kept and not atomic.is_tmp(f):
          f.unlink(missing_ok=True)  # a step LatestN deleted

  def verify(self, step: int) -> bool:
    """True when step's files match their recorded sums; False when none
    were recorded (a run killed between the save and its sums, or trained
    before they existed: only orbax's own checks then); CorruptCheckpoint
    naming the first file that differs."""
    path = self.sums_dir / f"{step}.json"
    try:
      record = atomic.checked(json.loads(path.read_text()), path,
                              CorruptCheckpoint)
      want = record["files"]
    except FileNotFoundError:
      return False
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError,
            TypeError) as e:
      raise CorruptCheckpoint(f"{path}: not a checksum record ({e})") from None
    folder = self.directory / str(step)
    got = _file_sums(folder) if folder.is_dir() else {}
    for rel, (size, digest) in sorted(want.items()):
      f = folder / rel
      if rel not in got:
        raise CorruptCheckpoint(f"{f}: missing (saved with {size} bytes)")
      if got[rel][0] != size:
        raise CorruptCheckpoint(f"{f}: {got[rel][0]} bytes, saved with "
                                f"{size} (truncated or overwritten)")
      if got[rel][1] != digest:
        raise CorruptCheckpoint(f"{f}: checksum differs from the one "
                                "recorded when it was saved (corrupt)")
    return True

  def restore(self, step: int, variables_like, train_leaves_like):
    """(variables, train leaves, data state) with the targets' structure;
    CorruptCheckpoint if its files differ from their recorded sums."""
    self.verify(step)
    train_like = {str(i): leaf for i, leaf in enumerate(train_leaves_like)}
    out = self.manager.restore(step, args=ocp.args.Composite(
        params=ocp.args.StandardRestore(_abstract(variables_like)),
        train=ocp.args.StandardRestore(_abstract(train_like)),
        data=ocp.args.JsonRestore()))
    leaves = [out["train"][str(i)] for i in range(len(train_leaves_like))]
    return out["params"], leaves, dict(out["data"])

  def restore_variables(self, step: int | None = None):
    """The model variables alone (for inference), as numpy arrays."""
    step = self.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"{self.directory}: no complete checkpoint")
    if step not in self.all_steps():
      raise FileNotFoundError(f"{self.directory}: no checkpoint at step "
                              f"{step}; there are {self.all_steps()}")
    self.verify(step)
    out = self.manager.restore(step, args=ocp.args.Composite(
        params=ocp.args.StandardRestore(self._local_target(step))))
    return jax.tree.map(np.asarray, out["params"]), step

  def _local_target(self, step: int):
    """The params item's shapes and dtypes, placed on this process's first
    device: without a target orbax restores onto the devices it was saved
    from, and a run trained on 2 devices or hosts would not read on 1."""
    with ocp.StandardCheckpointer() as reader:
      meta = reader.metadata(self.directory / str(step) / "params")
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(
        lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=device),
        meta.item_metadata)

  def wait(self) -> None:
    self.manager.wait_until_finished()
    self._record_sums()

  def close(self) -> None:
    if self._pending:
      self.wait()
    self.manager.close()


def _abstract(tree):
  def leaf(x):
    x = jax.numpy.asarray(x) if not isinstance(x, jax.Array) else x
    return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding)
  return jax.tree.map(leaf, tree)
