"""posejax.eval.ensemble: the average of runs' per-frame predictions."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from posejax import geometry
from posejax.eval import ensemble
from posejax.eval import evaluation


def _write_member(workdir, names, pred, true, split="testA"):
  pos_err, rot_err = geometry.label_errors(pred, true)
  (workdir / "eval").mkdir(parents=True)
  evaluation.write_frames_csv(workdir / "eval" / f"{split}.csv", names,
                              pred, true, pos_err, rot_err)


def _frames(n, rng):
  r = geometry.random_rotations(n, rng)
  p = rng.normal(scale=10.0, size=(n, 3))
  return geometry.label_from_pose(r, p)


def test_opposite_errors_cancel_and_the_summary_names_its_members(tmp_path):
  rng = np.random.default_rng(0)
  names = [f"frame_{i:03d}" for i in range(6)]
  true = _frames(6, rng)
  r_true, p_true = geometry.pose_from_label(true)
  axis = rng.normal(size=(6, 3))
  axis /= np.linalg.norm(axis, axis=1, keepdims=True)
  shift = rng.normal(size=(6, 3))
  members = []
  for sign in (1.0, -1.0):
    turn = Rotation.from_rotvec(sign * 2.0 * axis, degrees=True).as_matrix()
    pred = geometry.label_from_pose(r_true @ turn, p_true + sign * shift)
    w = tmp_path / f"seed{len(members)}"
    _write_member(w, names, pred, true)
    members.append(w)
  # A member may be an eval folder, as `evaluate --step N` writes.
  step_dir = members[1] / "eval" / "step_800"
  step_dir.mkdir()
  (members[1] / "eval" / "testA.csv").rename(step_dir / "testA.csv")
  members[1] = step_dir
  out = tmp_path / "ens"
  assert ensemble.main([str(m) for m in members] + ["--out", str(out)]) == 0
  s = json.loads((out / "eval" / "testA.json").read_text())
  assert s["count"] == 6
  assert s["median_position_m"] < 1e-6
  assert s["median_rotation_deg"] < 1e-4
  assert s["member_median_rotation_deg"] == pytest.approx([2.0, 2.0], rel=1e-4)
  assert s["members"] == [str(members[0] / "eval" / "testA.csv"),
                          str(step_dir / "testA.csv")]
  frames = evaluation.read_frames_csv(out / "eval" / "testA.csv")
  assert frames["names"] == names
  np.testing.assert_allclose(frames["true"], true, atol=1e-6)


def test_members_that_scored_other_frames_or_labels_are_named(tmp_path, capsys):
  rng = np.random.default_rng(1)
  names = ["a", "b", "c"]
  true = _frames(3, rng)
  _write_member(tmp_path / "w0", names, true, true)
  _write_member(tmp_path / "w1", ["a", "c", "b"], true, true)
  _write_member(tmp_path / "w2", names, true, _frames(3, rng))
  with pytest.raises(evaluation.EvalError, match="w1.*frames"):
    ensemble.score([tmp_path / "w0", tmp_path / "w1"], tmp_path / "e")
  with pytest.raises(evaluation.EvalError, match="w2.*other labels"):
    ensemble.score([tmp_path / "w0", tmp_path / "w2"], tmp_path / "e")
  assert ensemble.main([str(tmp_path / "w0"), str(tmp_path / "missing"),
                        "--out", str(tmp_path / "e")]) == 2
  assert "missing/eval/testA.csv: no per-frame predictions" in (
      capsys.readouterr().err)
  assert not (tmp_path / "e" / "eval" / "testA.json").exists()
