"""Evaluation: trained runs and test shards in, errors, figures and tables out.

Takes the workdirs of training and the scene's test splits, and gives the
per-frame errors and their summaries, the baselines that learn nothing, and
the figures and tables that report them. In it: the localization errors
(`metrics`), scoring a split and its eval/ files (`evaluation`), the
nearest-neighbour retrieval baseline (`retrieval`), result figures
(`figures`, `training_curves`, drawn with `plotting`), the paper's Table 2
with the runs behind it (`report`), the experiment files' sweeps
(`sweeps`) and the runner that trains and scores their points (`runner`),
and the demo's report (`demo_report`). The `evaluate`, `predict`, `sweep`
and `demo` commands drive them.
"""
