"""PoseNet* (Kendall et al. 2015): GoogLeNet whose three classifiers become
pose regressors: a 2048-d FC, then xyz + quaternion (7 outputs) per head.

The same network as GoogLePose with 7 outputs; the loss (losses.posenet, head
weights 0.3 / 0.3 / 1 in configs/posenet.py) is what differs.
"""

from __future__ import annotations

from posejax.models import googlenet


class Model(googlenet.Model):
  num_outputs: int = 7
  head_dim: int = 2048
