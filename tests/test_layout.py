"""The package's shape: every module belongs to one pipeline stage, and
imports go from a stage to itself or to an earlier one, never in a loop.

The stages, in pipeline order (docs/decisions.md, "Layout"): the shared
base, then scene preparation, synthesis, training and evaluation. A new
module must be placed here, so the map cannot fall behind the code.
"""

import ast
import pathlib

STAGES = ("base", "scene", "synth", "train", "eval")

STAGE_OF = {
    # The shared base: pose math and the camera model, configs, shards, the
    # renderer every stage draws with (procedural captures too), atomic writes.
    "posejax": "base", "geometry": "base", "configlib": "base",
    "shards": "base", "imaging": "base", "atomic": "base", "render": "base",
    "ply": "base",
    # Scene preparation: a capture in, a gravity-up metric scene directory out.
    "video": "scene", "pairing": "scene", "sfm": "scene", "align": "scene",
    "formats": "scene", "labels": "scene", "scene_dir": "scene",
    "prepare": "scene", "procedural": "scene",
    # Synthesis: the dense model, the sampler and the rendered shards.
    "stereo": "synth", "dense": "synth", "sampler": "synth",
    "shaders": "synth", "synthesize": "synth", "fidelity": "synth",
    "coverage": "synth",
    # Training: models, losses, optimizer, input pipeline, checkpoints.
    "models": "train", "losses": "train", "optim": "train",
    "input_pipeline": "train", "checkpointing": "train", "train": "train",
    "inference": "train", "convert_torch": "train", "logger": "train",
    # Evaluation: metrics, scoring, prediction, figures, tables, sweeps.
    "metrics": "eval", "evaluate": "eval", "retrieval": "eval",
    "predict": "eval", "figures": "eval", "report": "eval", "sweep": "eval",
    "demo": "eval",
}

ROOT = pathlib.Path(__file__).resolve().parents[1] / "posejax"


def module_name(path: pathlib.Path, root: pathlib.Path) -> str:
  parts = path.relative_to(root.parent).with_suffix("").parts
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: pathlib.Path) -> dict[str, set[str]]:
  """Module -> the package's modules it imports, at any depth of the file
  (imports inside functions count: they load at run time all the same)."""
  files = {module_name(f, root): f for f in sorted(root.rglob("*.py"))}
  pkg = root.name
  graph = {}
  for mod, f in files.items():
    deps = set()
    for node in ast.walk(ast.parse(f.read_text(), str(f))):
      if isinstance(node, ast.Import):
        deps |= {a.name for a in node.names if a.name.split(".")[0] == pkg}
      elif (isinstance(node, ast.ImportFrom) and node.level == 0
            and node.module and node.module.split(".")[0] == pkg):
        for a in node.names:  # `from pkg import mod` names a module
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
  parts = mod.split(".")
  return STAGE_OF.get(parts[1] if len(parts) > 1 else parts[0])


def backward_imports(graph: dict[str, set[str]]) -> list[str]:
  """'a (stage) -> b (stage)' for each import into a later stage."""
  bad = []
  for mod, deps in sorted(graph.items()):
    for d in sorted(deps):
      s, t = stage_of(mod), stage_of(d)
      if STAGES.index(t) > STAGES.index(s):
        bad.append(f"{mod} ({s}) -> {d} ({t})")
  return bad


def test_every_module_has_a_stage():
  unplaced = sorted(m for m in import_graph(ROOT) if stage_of(m) is None)
  assert not unplaced, f"place these in test_layout.STAGE_OF: {unplaced}"
  assert set(STAGE_OF.values()) <= set(STAGES)


def test_no_import_loops():
  cycle = find_cycle(import_graph(ROOT))
  assert cycle is None, "import loop: " + " -> ".join(cycle)


def test_no_import_from_a_later_stage():
  bad = backward_imports(import_graph(ROOT))
  assert not bad, "imports into a later stage:\n" + "\n".join(bad)


def test_the_checks_see_a_loop_and_a_backward_import(tmp_path):
  pkg = tmp_path / "posejax"
  (pkg / "models").mkdir(parents=True)
  (pkg / "__init__.py").write_text("")
  (pkg / "models" / "__init__.py").write_text(
      "from posejax.models import layers\n")
  (pkg / "models" / "layers.py").write_text("")
  (pkg / "stereo.py").write_text("def f():\n  from posejax import dense\n")
  (pkg / "dense.py").write_text("from posejax.stereo import f\n")
  (pkg / "geometry.py").write_text("import posejax.metrics\n")
  (pkg / "metrics.py").write_text("")
  graph = import_graph(pkg)
  assert graph["posejax.models"] == set()  # its own parts are not a loop
  assert find_cycle(graph) in (["posejax.dense", "posejax.stereo", "posejax.dense"],
                               ["posejax.stereo", "posejax.dense", "posejax.stereo"])
  assert backward_imports(graph) == [
      "posejax.geometry (base) -> posejax.metrics (eval)"]

