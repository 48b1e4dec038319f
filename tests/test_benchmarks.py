"""The benchmark CLIs run at a tiny size and write the JSON they document.

Timings are not checked (they are measurements, and this machine is
shared); what is checked is that a later change can still be compared
against the recorded numbers: the commands run and keep their keys.
"""

import json
import subprocess
import sys

import pytest

from benchmarks import train_step


def test_train_step_jax_side_writes_documented_json(tmp_path):
  out = tmp_path / "step.json"
  rc = train_step.main(["--model", "caffenet", "--image_size", "64",
                        "--batch", "4", "--accum", "2", "--width", "0.125",
                        "--steps", "1", "--repeats", "2", "--warmup", "1",
                        "--skip_torch", "--json", str(out),
                        # jax has started in this process: no config flags
                        "--xla_flags", ""])
  assert rc == 0
  data = json.loads(out.read_text())
  assert data["batch"] == 4 and data["accum"] == 2
  assert data["posejax_img_per_s"] > 0
  assert len(data["posejax_step_s"]) == 2
  assert data["settle"] == 1  # an untimed step before each repeat
  # FLOPs come from XLA's cost analysis of the compiled step: a real count.
  assert data["flops_per_step"] > 1e6
  assert data["posejax_gflops"] > 0
  assert data["cpu"]["cores"] >= 1
  assert "ratio" not in data  # no torch side, no ratio to report


def test_train_step_both_sides_give_a_ratio(tmp_path):
  """torch and JAX in one run; the ratio is the ratio of their medians."""
  pytest.importorskip("torch")
  out = tmp_path / "step.json"
  rc = train_step.main(["--model", "caffenet", "--image_size", "64",
                        "--batch", "2", "--steps", "1", "--repeats", "1",
                        "--warmup", "0", "--order", "blocks",
                        "--json", str(out),
                        "--xla_flags", ""])  # jax has started here
  assert rc == 0
  data = json.loads(out.read_text())
  for key in ("posejax_img_per_s", "pytorch_img_per_s", "ratio"):
    assert data[key] > 0, key
  assert data["order"] == "blocks"
  assert data["ratio"] == pytest.approx(
      data["posejax_img_per_s"] / data["pytorch_img_per_s"])
  assert all(v is not None for v in (data["posejax_last_loss"],
                                     data["pytorch_last_loss"]))


def test_train_step_rejects_a_batch_accum_cannot_split(capsys):
  with pytest.raises(SystemExit) as e:
    train_step.main(["--batch", "10", "--accum", "3"])
  assert e.value.code != 0
  assert "not a multiple of --accum" in capsys.readouterr().err


@pytest.mark.slow
def test_xla_flag_sweep_reports_a_rejected_flag_as_failed(tmp_path):
  out = tmp_path / "sweep.json"
  proc = subprocess.run(
      [sys.executable, "-m", "benchmarks.xla_flags", "--model", "caffenet",
       "--image_size", "64", "--batch", "2", "--steps", "1", "--repeats", "1",
       "--sets", "baseline", "--set", "bogus=--xla_cpu_no_such_flag=true",
       "--width", "0.125", "--skip_torch", "--json", str(out)],
      capture_output=True, text=True, check=False)
  assert proc.returncode == 0, proc.stderr
  rows = {r["set"]: r for r in json.loads(out.read_text())["rows"]}
  assert rows["baseline"]["rc"] == 0
  assert rows["baseline"]["posejax_img_per_s"] > 0
  assert rows["bogus"]["rc"] != 0 and rows["bogus"]["error"]



def test_profile_step_names_the_ops_of_a_traced_step(tmp_path):
  """benchmarks.profile_step traces the real step and sums per-op time."""
  from benchmarks import profile_step  # pylint: disable=g-import-not-at-top
  out = tmp_path / "profile.json"
  rc = profile_step.main(["--model", "caffenet", "--image_size", "64",
                          "--batch", "2", "--width", "0.125", "--steps", "1",
                          "--top", "5", "--json", str(out),
                          "--xla_flags", ""])  # jax has started here
  assert rc == 0
  data = json.loads(out.read_text())
  ops = data["op_ms_per_step"]
  assert ops and all(v >= 0 for v in ops.values())
  # Named XLA ops (fusions, convolutions), not the executor's own spans.
  assert any("fusion" in name or "convolution" in name for name in ops)


@pytest.mark.slow
def test_prepare_scaling_fits_an_exponent_over_tiny_captures(tmp_path):
  """Two tiny stadium captures (12 and 24 frames): the rows carry the
  stages, pairs and label error, and the exponent is their slope."""
  from benchmarks import prepare_scaling  # pylint: disable=g-import-not-at-top
  out = tmp_path / "scaling.json"
  assert prepare_scaling.main(["--workdir", str(tmp_path / "w"), "--preset",
                               "tiny", "--frames", "12,24", "--json",
                               str(out)]) == 0
  data = json.loads(out.read_text())
  rows = data["video"]["rows"]
  assert [r["frames"] for r in rows] == [12, 24]
  assert all(r["pairs"] > 0 and r["registered"] > 0.5 for r in rows)
  assert {"sfm_features", "sfm_matching", "sfm_mapping"} <= set(
      rows[0]["stages_s"])
  assert data["video"]["exponent"] == pytest.approx(prepare_scaling.exponent(
      [12, 24], [r["prepare_s"] for r in rows]))


def test_dense_build_benchmark_times_both_surfaces_side_by_side(
    tmp_path, tmp_path_factory):
  from benchmarks import dense_build  # pylint: disable=g-import-not-at-top
  from test_dense import room_with_dense  # pylint: disable=g-import-not-at-top
  room = room_with_dense(tmp_path_factory)
  out = tmp_path / "dense.json"
  assert dense_build.main(["--scene_dir", str(room), "--preset", "tiny",
                           "--json", str(out)]) == 0
  data = json.loads(out.read_text())
  assert set(data["builds"]) == {"views", "fused"}
  assert data["ratio_to_views"]["views"] == 1.0
  assert data["builds"]["fused"]["fused"]["voxel"] > 0
  assert not (room / "dense_build").exists()  # scratch copies only
  assert dense_build.main(["--scene_dir", str(room), "--surfaces",
                           "poisson"]) == 2


def test_inference_benchmark_times_jax_the_file_and_onnx_side_by_side(
    tmp_path):
  pytest.importorskip("jax2onnx")
  out = tmp_path / "inference.json"
  res = subprocess.run(
      [sys.executable, "-m", "benchmarks.inference", "--families", "posenet",
       "--preset", "tiny", "--runs", "3", "--structure", "none", "--json",
       str(out)], capture_output=True, text=True, check=False)
  assert res.returncode == 0, res.stderr[-3000:]
  (row,) = json.loads(out.read_text())["models"]
  for key in ("jax", "file", "onnx", "photo"):
    assert row[f"{key}_p50_ms"] > 0 and row[f"{key}_p99_ms"] >= row[
        f"{key}_p50_ms"]
  assert row["file_mb"] > 0 and row["onnx_mb"] > 0 and row["image_size"] == 64
