"""Error against the number of synthesized training photos (1k, 3k, 10k,
30k, ...), GoogLePose on stadium.

    python -m posejax.sweep experiments/scaling.py --scene_dir data/stadium \
        --preset demo --workdir_root runs [--set sizes=1000,3000]

Each run trains on the first N photos of the preset's synthesized train
split (shuffled before they were sharded, so a prefix is a uniform sample)
for the same number of optimizer steps, so the runs differ only in how many
distinct photos they see. Sizes larger than the synthesis holds are left
out and listed in the table.
"""

from posejax import sweep

NAME = "scaling"
SIZE_FIELD = "input.max_train_images"
SIZES = (1000, 3000, 10000, 30000, 100000)


def _available(ctx) -> int:
  from posejax import evaluate, shards  # pylint: disable=g-import-not-at-top,g-multiple-import
  import ml_collections  # pylint: disable=g-import-not-at-top
  cfg = ml_collections.ConfigDict({"scene_dir": ctx.scene_dir,
                                   "preset": ctx.preset, "synth_name": ""})
  root, _, _ = evaluate.resolve_split(cfg, "testB")
  return len(shards.ShardedSplit(root, "train"))


def _sizes(ctx):
  if "sizes" in ctx.extra:
    return tuple(int(s) for s in ctx.extra["sizes"].split(","))
  return SIZES


def get_sweep(ctx):
  from posejax import report as table  # pylint: disable=g-import-not-at-top
  spec = table.config_spec("googlepose", ctx.preset, ctx.scene_dir)
  have = _available(ctx)
  sizes = [n for n in _sizes(ctx) if n <= have] or [have]
  return [{"name": f"n={n}", "config": spec, "eval": ["testA", "testB"],
           "overrides": {SIZE_FIELD: n}} for n in sizes]


def report(records, ctx):
  have = _available(ctx)
  skipped = [n for n in _sizes(ctx) if n > have]
  text = sweep.default_report(records, ctx)
  if skipped:
    text += (f"\n\nThe synthesis holds {have} train photos; not run: "
             f"{', '.join(map(str, skipped))} (a larger preset or "
             "`synthesize` run would make them).")
  return text
