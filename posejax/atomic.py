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
import hashlib
import json
import os
import pathlib
import secrets

_TAG = ".tmp-"


def safe_name(name, source, error=ValueError) -> str:
  """`name` if it is a relative name that stays inside any folder it is
  joined to, else `error` naming `source` (the file it was read from).

  The one check for names read from disk (labels, split.json, shard
  records, pose files, COLMAP models) before they become paths:
  "../../x/victim" must not become a write outside the output folder.
  Sub-folders are fine (7-Scenes names are "seq-01/frame-000000").
  """
  if not isinstance(name, str):
    raise error(f"{source}: image name {name!r} is not a string")
  parts = pathlib.PurePosixPath(name).parts
  if (not name or "\\" in name or "\0" in name or name.startswith("/")
      or any(part in ("..", ".") for part in parts)):
    raise error(f"{source}: image name {name!r} is not a relative name "
                "inside the output folder (no '..', no leading '/'); rename "
                "it")
  return name


def inside(folder, name, source, suffix: str = "",
           error=ValueError) -> pathlib.Path:
  """folder / (name + suffix) for a name read from `source` (safe_name)."""
  return pathlib.Path(folder) / f"{safe_name(name, source, error)}{suffix}"


# A JSON object posejax writes carries the SHA-256 of the rest of it under
# this key (with_checksum), checked where it is read (checked): a flipped
# digit in a camera, a count or a mean is named, not used.
CHECKSUM_KEY = "sha256"


def _canonical(obj) -> bytes:
  return json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()


def with_checksum(obj: dict) -> dict:
  body = {k: v for k, v in obj.items() if k != CHECKSUM_KEY}
  return {**body, CHECKSUM_KEY: hashlib.sha256(_canonical(body)).hexdigest()}


def checked(obj, source, error=ValueError) -> dict:
  """`obj` (a JSON object read from `source`) without its checksum, or
  `error` when the checksum does not match; objects without one (written
  before it existed) pass as they are."""
  if not isinstance(obj, dict) or CHECKSUM_KEY not in obj:
    return obj
  body = {k: v for k, v in obj.items() if k != CHECKSUM_KEY}
  if hashlib.sha256(_canonical(body)).hexdigest() != obj[CHECKSUM_KEY]:
    raise error(f"{source}: its checksum does not match its content (edited "
                "by hand or corrupt)")
  return body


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


@contextlib.contextmanager
def exclusive(path, what: str, error=RuntimeError):
  """The lock on `path` for the block, or at once `error` naming the
  process that holds it: for work that must have one writer (a training
  workdir, a scene being prepared). The holder's pid is in the file, which
  is removed when the block ends."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  with open(path, "a+") as f:
    try:
      fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      f.seek(0)
      holder = f.read().strip() or "unknown"
      raise error(f"{path.parent}: another {what} (pid {holder}) is writing "
                  f"it ({path.name} is held); wait for it to finish or use "
                  "another folder") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    try:
      yield
    finally:
      path.unlink(missing_ok=True)  # still held: no one else is in the block
      fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def describe(e: OSError) -> str:
  """One line for an OSError a user can act on: the path and the cause
  ("... : Read-only file system", "... : No space left on device")."""
  where = e.filename if e.filename is not None else "(unknown path)"
  return f"{where}: {e.strerror or e}"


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
