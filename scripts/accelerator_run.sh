#!/usr/bin/env bash
# The paper's sizes on one accelerator, in three steps (docs/accelerator.md):
#
#   scripts/accelerator_run.sh pack [PRESET]     here: prepare the built-in
#       stadium, build its dense model, and bundle what must travel into
#       .accel/ (scene, real shards as JPEG, wheels, EGL loaders), measured
#       against the device's 64 MiB
#   scripts/accelerator_run.sh device [PRESET]   there: synthesize on the
#       device, train GoogLePose-dagger and PoseNet*, evaluate on testA and
#       testB; results into $OUT (the device tool's folder)
#   scripts/accelerator_run.sh unpack DIR        here: DIR (what came back)
#       into experiments/results/gpu/
#
# PRESET is gpu (full width, 224 px, 20k photos) or tiny (the CPU check in
# tests/test_accelerator.py). Environment: BUNDLE (.accel), WORK (where the
# device step writes; runs/accelerator), OUT (results; $WORK/out unless the
# device tool set it), PYTHON (python3, else .venv's), PHOTOS and STEPS
# (override the preset's photo count and train steps), TRAIN_FLAGS (more
# --config.a.b=v for both trainings, space-separated), SYNTH_PROCS
# (synthesis processes; half the cores, at most 8), MODELS, RESULTS_DIR.
# With the device tool: run(command="bash scripts/accelerator_run.sh device",
# carry=[".accel"], timeout_s=600).
set -euo pipefail
cd "$(dirname "$0")/.."
verb=${1:-}
preset=${2:-gpu}
BUNDLE=${BUNDLE:-.accel}
WORK=${WORK:-runs/accelerator}
if [[ -z "${PYTHON:-}" ]]; then
  if [[ -x .venv/bin/python ]]; then PYTHON=.venv/bin/python; else PYTHON=python3; fi
fi
MODELS=${MODELS:-googlepose_dagger posenet_star}
die() { echo "accelerator_run: $*" >&2; exit 1; }
if [[ $verb == pack || $verb == device ]]; then
  case "$preset" in
    gpu) capture=demo; shard_size=256 ;;
    tiny) capture=tiny; shard_size=64 ;;
    *) die "preset '$preset': use gpu or tiny" ;;
  esac
fi

pack() {
  local scene="$WORK/scene_$preset"
  if [[ ! -f "$scene/scene.json" ]]; then
    "$PYTHON" -m posejax.prepare --scene stadium --preset "$capture" \
        --shard_size "$shard_size" --out "$scene" --overwrite
  fi
  "$PYTHON" -m posejax.synth.dense --scene_dir "$scene" --preset "$capture"
  local wheels=()
  [[ "${NO_WHEELS:-0}" == 1 ]] && wheels=(--no_wheels)
  "$PYTHON" scripts/accelerator_bundle.py pack --scene_dir "$scene" \
      --bundle "$BUNDLE" "${wheels[@]}"
  if [[ "${NO_WHEELS:-0}" != 1 ]]; then
    # EGL and GL loaders for rendering on the device's GPU (its README).
    local o=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64
             -oDir::State::Lists=/tmp/posejax-apt-lists)
    mkdir -p "$BUNDLE/gl" /tmp/posejax-apt-lists/partial
    apt-get "${o[@]}" update -qq
    (cd "$BUNDLE/gl" && apt-get "${o[@]}" download -qq libegl1 libglvnd0 \
        libopengl0 libgl1 libglx0 libgles2)
  fi
  git rev-parse --short HEAD > "$BUNDLE/commit" 2>/dev/null || echo unknown > "$BUNDLE/commit"
  echo "bundle: $BUNDLE ($(du -sh "$BUNDLE" | cut -f1)); working tree + bundle:"
  "$PYTHON" - "$BUNDLE" <<'EOF'
import json, pathlib, sys
sys.path.insert(0, "scripts")
import accelerator_bundle as b
bundle = pathlib.Path(sys.argv[1])
total = b.tree_bytes(bundle) + b.working_tree_bytes(exclude=(bundle,))
print(f"  {total / 2**20:.1f} MiB of {b.LIMIT_MIB} MiB")
if total > b.LIMIT_MIB * 2**20:
  sys.exit(f"accelerator_run: {total / 2**20:.1f} MiB will not travel")
EOF
}

stage() {  # stage NAME CMD...: runs CMD, appends its wall time to stages.jsonl
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  echo "== $name: $*"
  "$@"
  local t1; t1=$(date +%s.%N)
  "$PYTHON" -c "import json,sys; print(json.dumps({'stage': sys.argv[1], 'seconds': float(sys.argv[3]) - float(sys.argv[2])}))" \
      "$name" "$t0" "$t1" >> "$results/stages.jsonl"
  collect
}

collect() {  # what comes back: one archive, run.json and stages.jsonl
  tar czf "$OUT/results.tar.gz.tmp" -C "$results" . && \
      mv "$OUT/results.tar.gz.tmp" "$OUT/results.tar.gz"
  cp "$results/run.json" "$results/stages.jsonl" "$OUT/"
}

synthesize() {
  local procs=${SYNTH_PROCS:-$(( $(nproc) / 2 < 8 ? $(nproc) / 2 : 8 ))}
  (( procs < 1 )) && procs=1
  local extra=()
  [[ -n "${PHOTOS:-}" ]] && extra=(--sampler "num_photos=$PHOTOS")
  local pids=() i
  # JAX on the CPU in these processes: each would otherwise take most of
  # the GPU's memory, which the renderer and the trainer need.
  for ((i = 0; i < procs; i++)); do
    JAX_PLATFORMS=cpu "$PYTHON" -m posejax.synthesize --scene_dir "$scene" \
        --preset "$preset" --shard "$i" --num_shards "$procs" "${extra[@]}" \
        > "$results/synth_$i.json" 2> "$results/synth_$i.log" &
    pids+=($!)
  done
  local failed=0
  for i in "${pids[@]}"; do wait "$i" || failed=1; done
  (( failed )) && { tail -5 "$results"/synth_*.log >&2; die "synthesis failed"; }
  # Every shard is done: this writes the manifest if no process did.
  JAX_PLATFORMS=cpu "$PYTHON" -m posejax.synthesize --scene_dir "$scene" \
      --preset "$preset" "${extra[@]}" > "$results/synth.json"
  sed -i "s/\"synth_processes\": [0-9]*/\"synth_processes\": $procs/" "$results/run.json"
}

train() {  # train MODEL: trains one Table-2 row
  local key=$1 spec
  case "$key" in
    googlepose_dagger) spec="configs/googlepose.py:preset=$preset,scene_dir=$scene,real_fraction=0.5" ;;
    googlepose) spec="configs/googlepose.py:preset=$preset,scene_dir=$scene" ;;
    posenet_star) spec="configs/posenet.py:preset=$preset,scene_dir=$scene" ;;
    *) die "model '$key': use googlepose_dagger, googlepose or posenet_star" ;;
  esac
  local steps=()
  [[ -n "${STEPS:-}" ]] && steps=("--config.total_steps=$STEPS")
  # shellcheck disable=SC2086  # TRAIN_FLAGS: more --config.a.b=v, split on spaces
  "$PYTHON" -m posejax.train --config "$spec" --workdir "$WORK/$key" \
      "${steps[@]}" ${TRAIN_FLAGS:-}
  mkdir -p "$results/$key"
  cp "$WORK/$key/metrics.jsonl" "$WORK/$key/config.json" "$results/$key/"
}

evaluate() {  # evaluate MODEL: testA and testB at the last checkpoint
  "$PYTHON" -m posejax.evaluate --workdir "$WORK/$1" --split testA --split testB
  cp -r "$WORK/$1/eval" "$results/$1/"
}

device() {
  [[ -f "$BUNDLE/bundle.json" ]] || die "$BUNDLE/bundle.json: missing; run 'scripts/accelerator_run.sh pack $preset' here first and carry $BUNDLE"
  # The wheels only where the packages are missing (not in this venv).
  if compgen -G "$BUNDLE/wheels/*.whl" > /dev/null && ! "$PYTHON" -c \
      "import ml_collections, grain, pyrender, tensorboardX, trimesh" 2> /dev/null; then
    "$PYTHON" -m pip install -q --no-index --no-deps --no-compile \
        --no-cache-dir --upgrade --target /tmp/posejax-site "$BUNDLE"/wheels/*.whl
    export PYTHONPATH=/tmp/posejax-site:${PYTHONPATH:-}
  fi
  if command -v nvidia-smi > /dev/null && [[ $EUID == 0 ]] \
      && compgen -G "$BUNDLE/gl/*.deb" > /dev/null; then
    for f in "$BUNDLE"/gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
    local egl=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
    [[ -f $egl ]] && export __EGL_VENDOR_LIBRARY_FILENAMES=$egl
  fi
  export PYTHONPATH=$PWD:${PYTHONPATH:-} PYTHONUNBUFFERED=1
  OUT=${OUT:-$WORK/out}
  results="$WORK/results"
  scene="$WORK/scene"
  mkdir -p "$OUT" "$results"
  : > "$results/stages.jsonl"
  "$PYTHON" - "$preset" "$(cat "$BUNDLE/commit" 2>/dev/null || echo unknown)" \
      "$MODELS" > "$results/run.json" <<'EOF'
import json, subprocess, sys
import jax
from posejax.eval import report
preset, commit, models = sys.argv[1:4]
backend = jax.default_backend()
device = (subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                         capture_output=True, text=True).stdout.strip()
          if backend == "gpu" else report.machine_description())
print(json.dumps({"preset": preset, "commit": commit, "models": models.split(),
                  "device": device, "backend": backend, "jax": jax.__version__,
                  "command": f"bash scripts/accelerator_run.sh device {preset}",
                  "photos": 0, "synth_processes": 0}, indent=2))
EOF
  stage restore "$PYTHON" scripts/accelerator_bundle.py restore \
      --bundle "$BUNDLE" --scene_dir "$scene"
  stage synthesize synthesize
  "$PYTHON" - "$scene/synth/$preset/manifest.json" "$results/run.json" <<'EOF'
import json, sys
m = json.load(open(sys.argv[1]))
run = json.load(open(sys.argv[2]))
run["photos"] = sum(s["count"] for s in m["splits"].values())
json.dump(run, open(sys.argv[2], "w"), indent=2)
EOF
  for key in $MODELS; do
    stage "train $key" train "$key"
    stage "evaluate $key" evaluate "$key"
  done
  echo "results: $OUT (results.tar.gz, run.json, stages.jsonl)"
}

unpack() {
  local from=${2:?usage: scripts/accelerator_run.sh unpack DIR}
  [[ -f "$from/results.tar.gz" ]] || die "$from/results.tar.gz: missing"
  local tmp; tmp=$(mktemp -d)
  tar xzf "$from/results.tar.gz" -C "$tmp"
  local dest=${RESULTS_DIR:-experiments/results/gpu}
  "$PYTHON" scripts/accelerator_bundle.py report --results "$tmp" --out "$dest"
  for key in "$tmp"/*/; do
    [[ -f "$key/metrics.jsonl" ]] && mkdir -p "$dest/$(basename "$key")" && \
        cp "$key/metrics.jsonl" "$key/config.json" "$dest/$(basename "$key")/" && \
        cp -r "$key/eval" "$dest/$(basename "$key")/"
  done
  rm -rf "$tmp"
}

case "$verb" in
  pack) pack ;;
  device) device ;;
  unpack) unpack "$@" ;;
  *) die "usage: scripts/accelerator_run.sh pack|device [gpu|tiny] | unpack DIR" ;;
esac
