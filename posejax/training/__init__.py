"""Training: shards and a config in, a checkpointed pose regressor out.

Takes the real and synthesized shards and a config, and gives a workdir of
checkpoints and metrics that evaluation loads. In it: the pose losses
(`losses`), the optimizer and learning-rate schedule (`optim`), the input
pipeline over the shards (`input_pipeline`), checkpoints (`checkpointing`),
the metrics log (`logger`), and loading a trained workdir as a predictor
(`inference`). The models themselves are in posejax.models, which belongs to
this stage too; the `train` command drives them.
"""
