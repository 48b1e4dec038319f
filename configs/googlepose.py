"""GoogLePose: GoogLeNet regressing [x, y, z, pitch, yaw, roll] (the paper).

Trained on synthesized photos (synth/<synth_name>, default the preset's
name); GoogLePose-dagger mixes in the real train frames: real_fraction=0.5
(half of each batch) or -1 (pooled, natural proportion).

Command:
  python -m posejax.train --config configs/googlepose.py:preset=demo,scene_dir=data/x \
      --workdir runs/googlepose
Result (GoogLePose-dagger, real_fraction=0.5, make demo on the stadium demo
scene, 2-core CPU, 2026-12-14; 163 s): testA median 8.63 m / 28.61 deg,
testB 11.84 m / 54.06 deg -- under-trained at these CPU sizes, see
docs/evaluation.md. The tiny preset runs in CI.
"""

from posejax import configlib, train


def get_config(arg=None):
  a = configlib.parse_arg(arg, preset="paper", scene_dir="", synth_name="",
                          real_fraction=0.0)
  c = train.base_config(a.preset, a.scene_dir, a.synth_name or a.preset,
                        "googlenet")
  c.data.real_fraction = a.real_fraction
  c.loss.aux_weights = {"aux1": 0.3, "aux2": 0.3}
  if a.preset == "paper":
    c.optim.base_lr, c.optim.decay_factor = 1e-6, 0.2
  return c
