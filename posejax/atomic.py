"""All-or-nothing files: a temporary name of this process, fsync, rename.

Every file the pipeline treats as done (a shard, a manifest, a label CSV, a
scene's JSON) is written under a sibling name unique to the writing process
and renamed into place. Unique, because `synthesize --shard i/n` runs
several processes over one folder at once, and a shared `x.tmp` let one
rename the other's half-written file. Synced before the rename (and the
folder after it), because a rename can reach the disk before the data
does, and after a power loss the done-marker would name a file of zeros.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import pathlib
import secrets

_TAG = ".tmp-"


def tmp_path(path) -> pathlib.Path:
  """A sibling of `path` that only this process writes; same suffix (np.save
  and PIL choose the format by it)."""
  path = pathlib.Path(path)
  return path.with_name(f"{path.stem}{_TAG}{os.getpid()}-"
                        f"{secrets.token_hex(4)}{path.suffix}")


def _fsync_dir(folder: pathlib.Path) -> None:
  try:
    fd = os.open(folder, os.O_RDONLY)
  except OSError:  # not every file system lets a folder be opened
    return
  try:
    os.fsync(fd)
  except OSError:
    pass
  finally:
    os.close(fd)


def commit(tmp, path) -> None:
  """Syncs `tmp`, renames it to `path`, and syncs the folder."""
  tmp, path = pathlib.Path(tmp), pathlib.Path(path)
  with open(tmp, "rb+") as f:
    os.fsync(f.fileno())
  os.replace(tmp, path)
  _fsync_dir(path.parent)


@contextlib.contextmanager
def writing(path, mode: str = "wb", **kwargs):
  """`with writing(p) as f:` writes p all or nothing (the temporary file is
  removed if the block raises)."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = tmp_path(path)
  try:
    with open(tmp, mode, **kwargs) as f:
      yield f
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)
  finally:
    if tmp.exists():
      tmp.unlink()


def write_text(path, text: str) -> None:
  with writing(path, "w") as f:
    f.write(text)


def write_bytes(path, data: bytes) -> None:
  with writing(path, "wb") as f:
    f.write(data)


@contextlib.contextmanager
def locked(path):
  """An exclusive lock on the file `path` for the block (flock: released by
  the kernel when the holder dies, so a kill never leaves it held)."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  with open(path, "a") as f:
    fcntl.flock(f.fileno(), fcntl.LOCK_EX)
    try:
      yield
    finally:
      fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def is_tmp(path) -> bool:
  return _TAG in pathlib.Path(path).name


def sweep(folder) -> list[pathlib.Path]:
  """Removes temporary files under `folder` left by processes that are gone
  (a kill mid-write); returns them. Live writers' files are kept."""
  removed = []
  for p in pathlib.Path(folder).rglob(f"*{_TAG}*"):
    if p.is_file() and owner_gone(p):
      p.unlink(missing_ok=True)
      removed.append(p)
  return removed


def owner_gone(path) -> bool:
  """True when `path` is a temporary name whose writing process is gone."""
  name = pathlib.Path(path).name
  if _TAG not in name:
    return False
  try:
    pid = int(name.split(_TAG, 1)[1].split("-", 1)[0])
  except ValueError:
    return False
  return pid != os.getpid() and not pid_alive(pid)


def die_with_parent(parent_pid: int) -> None:
  """In a child process: be killed when the parent dies (Linux prctl
  PR_SET_PDEATHSIG), so a SIGKILL of the parent leaves no orphan blocked
  on a pipe to it. Elsewhere a no-op."""
  import signal  # pylint: disable=g-import-not-at-top
  try:
    import ctypes  # pylint: disable=g-import-not-at-top
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # 1: PR_SET_PDEATHSIG
  except (OSError, AttributeError):
    return
  if os.getppid() != parent_pid:  # the parent died before the prctl
    os._exit(1)


def pid_alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:
    return True
  return True
