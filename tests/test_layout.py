"""The package's shape: every module belongs to one pipeline stage, and
imports go from a stage to itself or to an earlier one, never in a loop.

The stages, in pipeline order (docs/decisions.md, "Layout"): the shared
base, then scene preparation, synthesis, training and evaluation. A module's
stage is the folder it lives in; the top level holds only the base and the
commands users run as `python -m posejax.NAME`, each listed here with the
stage it drives. A new top-level module, or a new folder, fails until it is
placed, so the map cannot fall behind the code.
"""

import ast
import pathlib

STAGES = ("base", "scene", "synth", "train", "eval")

# A module in one of these folders (at any depth) is in the folder's stage.
FOLDER_STAGE = {
    # Scene preparation: a capture in, a gravity-up metric scene directory
    # out (procedural captures are in scene/procedural/).
    "scene": "scene",
    # Synthesis: the dense model, the sampler, the shaders and their checks.
    "synth": "synth",
    # Training: the models by name, and losses, optimizer, input pipeline,
    # checkpoints, the metrics log, loading a run for inference.
    "models": "train", "training": "train",
    # Evaluation: metrics, the retrieval baseline, figures, tables.
    "eval": "eval",
}

# The shared base, at the top level: pose math and the camera model,
# configs, shards, the renderer every stage draws with (procedural captures
# too), atomic writes, point clouds, and what each preset name sets.
BASE = {"geometry", "camera", "configlib", "shards", "imaging", "atomic",
        "render", "ply", "presets"}

# The commands, at the top level, each in the stage it drives.
COMMANDS = {"prepare": "scene", "synthesize": "synth", "train": "train",
            "evaluate": "eval", "predict": "eval", "demo": "eval",
            "sweep": "eval", "export": "eval"}

# The Python API a user imports, at the top level: a trained localizer as
# one file, the poses it answers with, its ONNX form. They query trained
# runs, so they sit in the last stage.
API = {"localizer": "eval", "poses": "eval", "onnx_export": "eval"}

ROOT = pathlib.Path(__file__).resolve().parents[1] / "posejax"


def module_name(path: pathlib.Path, root: pathlib.Path) -> str:
  parts = path.relative_to(root.parent).with_suffix("").parts
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_files(root: pathlib.Path) -> dict[str, pathlib.Path]:
  return {module_name(f, root): f for f in sorted(root.rglob("*.py"))}


def import_graph(root: pathlib.Path) -> dict[str, set[str]]:
  """Module -> the package's modules it imports, at any depth of the file
  (imports inside functions count: they load at run time all the same)."""
  files = module_files(root)
  pkg = root.name
  graph = {}
  for mod, f in files.items():
    deps = set()
    for node in ast.walk(ast.parse(f.read_text(), str(f))):
      if isinstance(node, ast.Import):
        deps |= {a.name for a in node.names if a.name.split(".")[0] == pkg}
      elif (isinstance(node, ast.ImportFrom) and node.level == 0
            and node.module and node.module.split(".")[0] == pkg):
        for a in node.names:  # `from pkg.stage import mod` names a module
          sub = f"{node.module}.{a.name}"
          deps.add(sub if sub in files else node.module)
    deps.discard(mod)
    # A package's own submodules are its parts, not a dependency.
    graph[mod] = {d for d in deps if not d.startswith(mod + ".")}
  return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
  """One import cycle as [a, b, ..., a], or None."""
  state: dict[str, int] = {}  # 1 on the stack, 2 done
  stack: list[str] = []

  def visit(m):
    state[m] = 1
    stack.append(m)
    for d in sorted(graph.get(m, ())):
      if state.get(d) == 1:
        return stack[stack.index(d):] + [d]
      if d not in state and (found := visit(d)):
        return found
    stack.pop()
    state[m] = 2
    return None

  for m in sorted(graph):
    if m not in state and (found := visit(m)):
      return found
  return None


def stage_of(mod: str) -> str | None:
  """The stage of a dotted module name, or None when it has no place."""
  parts = mod.split(".")
  if len(parts) == 1:  # the package's own __init__
    return "base"
  if parts[1] in FOLDER_STAGE:
    return FOLDER_STAGE[parts[1]]
  if len(parts) == 2:
    if parts[1] in BASE:
      return "base"
    return COMMANDS.get(parts[1]) or API.get(parts[1])
  return None


def unplaced(root: pathlib.Path) -> list[str]:
  """A line for each file that sits where no stage is."""
  bad = []
  for f in sorted(root.rglob("*.py")):
    rel = f.relative_to(root)
    if len(rel.parts) == 1:
      if f.stem != "__init__" and f.stem not in (BASE | COMMANDS.keys()
                                                 | API.keys()):
        bad.append(f"{root.name}/{rel}: a top-level module is the base or a "
                   "command (test_layout.BASE, COMMANDS)")
    elif rel.parts[0] not in FOLDER_STAGE:
      bad.append(f"{root.name}/{rel}: {rel.parts[0]}/ is not a stage folder "
                 "(test_layout.FOLDER_STAGE)")
  return bad


def backward_imports(graph: dict[str, set[str]]) -> list[str]:
  """'a (stage) -> b (stage)' for each import into a later stage."""
  bad = []
  for mod, deps in sorted(graph.items()):
    for d in sorted(deps):
      s, t = stage_of(mod), stage_of(d)
      if s and t and STAGES.index(t) > STAGES.index(s):  # None: unplaced
        bad.append(f"{mod} ({s}) -> {d} ({t})")
  return bad


# At most this many lines a module (DESIGN.md's style: modules of a few
# hundred lines, named for what they hold).
MAX_LINES = 400

# The one module that may import the XLA:CPU forms: the backend seam. The
# model families are written with plain flax layers (issue 43.5).
XLA_CPU = "posejax.models.xla_cpu"
XLA_CPU_SEAM = {"posejax.models.backends"}


def command_imports(graph: dict[str, set[str]]) -> list[str]:
  """'a -> b' for each module other than a command that imports a command:
  library code lives in the stages, so a command is thin and nothing
  depends on one."""
  commands = {f"{ROOT.name}.{c}" for c in COMMANDS}
  return [f"{mod} -> {d}" for mod, deps in sorted(graph.items())
          if mod not in commands for d in sorted(deps & commands)]


def long_modules(root: pathlib.Path, limit: int = MAX_LINES) -> list[str]:
  """'path: N lines' for each module over `limit` lines."""
  bad = []
  for f in sorted(root.rglob("*.py")):
    n = len(f.read_text().splitlines())
    if n > limit:
      bad.append(f"{root.name}/{f.relative_to(root)}: {n} lines")
  return bad


def xla_cpu_imports(graph: dict[str, set[str]]) -> list[str]:
  """Modules other than the backend seam that import the XLA:CPU forms,
  among the models (the families, layers) and anywhere else in posejax."""
  return sorted(m for m, deps in graph.items()
                if XLA_CPU in deps and m not in XLA_CPU_SEAM)


def test_every_module_has_a_stage():
  bad = unplaced(ROOT)
  assert not bad, "modules with no stage:\n" + "\n".join(bad)
  assert all(stage_of(m) for m in import_graph(ROOT))
  assert (set(FOLDER_STAGE.values()) | set(COMMANDS.values())
          | set(API.values())) <= set(STAGES)
  # The lists name what is there, so they cannot outlive a module.
  missing = sorted(n for n in BASE | COMMANDS.keys() | API.keys()
                   if not (ROOT / f"{n}.py").is_file())
  missing += sorted(f"{n}/" for n in FOLDER_STAGE if not (ROOT / n).is_dir())
  assert not missing, f"listed but not in posejax/: {missing}"
  # A stage folder's __init__ says what the stage takes and gives, and
  # re-exports nothing, so every import names the module it uses.
  for name in ("scene", "synth", "training", "eval"):
    body = ast.parse((ROOT / name / "__init__.py").read_text()).body
    assert [type(s) for s in body] == [ast.Expr], f"{name}/__init__.py"


def test_no_import_loops():
  cycle = find_cycle(import_graph(ROOT))
  assert cycle is None, "import loop: " + " -> ".join(cycle)


def test_no_import_from_a_later_stage():
  bad = backward_imports(import_graph(ROOT))
  assert not bad, "imports into a later stage:\n" + "\n".join(bad)


def test_no_module_imports_a_command():
  bad = command_imports(import_graph(ROOT))
  assert not bad, "modules importing a command:\n" + "\n".join(bad)


def test_no_module_is_over_400_lines():
  bad = long_modules(ROOT)
  assert not bad, f"modules over {MAX_LINES} lines:\n" + "\n".join(bad)


def test_only_the_backend_seam_imports_the_xla_cpu_forms():
  graph = import_graph(ROOT)
  assert XLA_CPU in graph and XLA_CPU_SEAM <= graph.keys()
  bad = xla_cpu_imports(graph)
  assert not bad, f"import {XLA_CPU} (use posejax.models.backends):\n" + (
      "\n".join(bad))


def test_the_checks_see_a_loop_a_backward_import_and_a_stray(tmp_path):
  pkg = tmp_path / "posejax"
  for folder in ("models", "synth", "eval", "misc"):
    (pkg / folder).mkdir(parents=True)
    (pkg / folder / "__init__.py").write_text("")
  (pkg / "__init__.py").write_text("")
  (pkg / "models" / "__init__.py").write_text(
      "from posejax.models import layers\n")
  (pkg / "models" / "layers.py").write_text("")
  (pkg / "synth" / "stereo.py").write_text(
      "def f():\n  from posejax.synth import dense\n")
  (pkg / "synth" / "dense.py").write_text(
      "from posejax.synth.stereo import f\n")
  (pkg / "geometry.py").write_text("import posejax.eval.metrics\n")
  (pkg / "eval" / "metrics.py").write_text("")
  (pkg / "prepare.py").write_text("from posejax import evaluate\n")
  (pkg / "evaluate.py").write_text("from posejax.eval import metrics\n")
  (pkg / "helpers.py").write_text("")
  (pkg / "misc" / "util.py").write_text("")
  graph = import_graph(pkg)
  assert graph["posejax.models"] == set()  # its own parts are not a loop
  assert find_cycle(graph) in (
      ["posejax.synth.dense", "posejax.synth.stereo", "posejax.synth.dense"],
      ["posejax.synth.stereo", "posejax.synth.dense", "posejax.synth.stereo"])
  assert backward_imports(graph) == [
      "posejax.geometry (base) -> posejax.eval.metrics (eval)",
      "posejax.prepare (scene) -> posejax.evaluate (eval)"]
  assert [line.split(":")[0] for line in unplaced(pkg)] == [
      "posejax/helpers.py", "posejax/misc/__init__.py", "posejax/misc/util.py"]
  assert stage_of("posejax.helpers") is None
  assert stage_of("posejax.misc.util") is None



def test_the_checks_see_a_command_import_a_long_module_and_xla_cpu(tmp_path):
  pkg = tmp_path / "posejax"
  (pkg / "models").mkdir(parents=True)
  (pkg / "eval").mkdir()
  for f in ("__init__.py", "models/__init__.py", "eval/__init__.py",
            "models/xla_cpu.py", "evaluate.py"):
    (pkg / f).write_text("")
  (pkg / "models" / "backends.py").write_text(
      "from posejax.models import xla_cpu\n")
  (pkg / "models" / "vgg.py").write_text("from posejax.models import xla_cpu\n")
  (pkg / "eval" / "report.py").write_text(
      "def f():\n  from posejax import evaluate\n")
  (pkg / "demo.py").write_text("from posejax import evaluate\n")
  (pkg / "eval" / "long.py").write_text("x = 1\n" * (MAX_LINES + 1))
  (pkg / "eval" / "fits.py").write_text("x = 1\n" * MAX_LINES)
  graph = import_graph(pkg)
  # demo is a command: a command may drive another.
  assert command_imports(graph) == [
      "posejax.eval.report -> posejax.evaluate"]
  assert long_modules(pkg) == [f"posejax/eval/long.py: {MAX_LINES + 1} lines"]
  assert xla_cpu_imports(graph) == ["posejax.models.vgg"]
