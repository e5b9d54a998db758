#!/usr/bin/env bash
# Reproduce both shipped checkpoints from an empty machine (README "Reproduce the shipped
# checkpoints"; see there for the time on this project's 2-core CPU machine). Every step
# resumes: rerun the script after an interruption and it goes on where it stopped. The DAgger
# rounds run without their closed-loop checks (--no-bench); `nmr dagger` without it adds them.
#
# Each model's chain: the base recipe (nmr train's defaults without the path head,
# --set path_head=false), calibration, a DAgger round; then the path head is fine-tuned into
# that round's file on fresh expert data (--set path_head=true, the default since it shipped),
# calibrated, and a second DAgger round, driven by the path-head file, makes the shipped file.
#
# After the expert's collection, the two models' chains run side by side, each with one torch
# thread and one collection worker (logs: runs/reproduce_{nmr,planar}.log): on two cores, two
# one-thread training runs make about 1.6 times the progress of one two-thread run.
set -euo pipefail
cd "$(dirname "$0")/.."
nmr collect --out data/nmr-train-v3 --episodes 144 --town-seeds train --seed 0
nmr collect --out data/nmr-val-v2 --episodes 10 --town-seeds val --seed 1
nmr collect --out data/nmr-ft-path --episodes 60 --town-seeds train --seed 7
mkdir -p runs
resume() { [ -f "runs/train/$1/last.pt" ] && echo --resume || true; }
chain() {
  local model=$1
  export OMP_NUM_THREADS=1
  [ -f "runs/train/$model-v4/model.pt" ] ||
    nmr train --model "$model" --seed 1 --precision bf16 --run-name "$model-v4" --threads 1 \
      --set path_head=false $(resume "$model-v4")
  [ -f "runs/ckpt/$model-v4.pt" ] ||
    nmr calibrate --ckpt "runs/train/$model-v4/model.pt" --out "runs/ckpt/$model-v4.pt"
  nmr dagger --model "$model" --rounds 1 --init "runs/ckpt/$model-v4.pt" --no-bench \
    --workers 1 --threads 1
  [ -f "runs/train/$model-ft-path/model.pt" ] ||
    nmr train --model "$model" --init "runs/dagger/$model-r1.pt" --data data/nmr-ft-path --val '' \
      --max-steps 3000 --lr 3e-4 --threads 1 --run-name "$model-ft-path" --set path_head=true \
      $(resume "$model-ft-path")
  [ -f "runs/ckpt/$model-ft-path.pt" ] ||
    nmr calibrate --ckpt "runs/train/$model-ft-path/model.pt" --data data/nmr-ft-path \
      --frames 200 --out "runs/ckpt/$model-ft-path.pt"
  nmr dagger --model "$model" --rounds 1 --init "runs/ckpt/$model-ft-path.pt" --no-bench \
    --expert-data data/nmr-ft-path --data-root data/dagger-path --out runs/dagger-path \
    --workers 1 --threads 1
  cp "runs/dagger-path/$model-r1.pt" "nmr_agent/checkpoints/$model.pt"
}
chain nmr > runs/reproduce_nmr.log 2>&1 &
nmr_chain=$!
chain planar > runs/reproduce_planar.log 2>&1 &
planar_chain=$!
failed=0
wait "$nmr_chain" || { failed=1; echo "the NMR chain failed: runs/reproduce_nmr.log" >&2; }
wait "$planar_chain" || { failed=1; echo "the planar chain failed: runs/reproduce_planar.log" >&2; }
exit "$failed"
