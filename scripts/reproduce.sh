#!/usr/bin/env bash
# Reproduce both shipped checkpoints from an empty machine (README "Reproduce the shipped
# checkpoints"; see there for the time on this project's 2-core CPU machine). Every step
# resumes: rerun the script after an interruption and it goes on where it stopped. The DAgger
# round runs without its closed-loop check (--no-bench); `nmr dagger` without it adds one.
#
# The data mixes the rolling and the Hills training towns and the hard protocol's scenario
# events (--hills-fraction, --hard-fraction). Each model's chain is `nmr train`'s defaults (the
# path head trained from the start), calibration, and one DAgger round on the same mix
# (`nmr dagger`'s defaults): the learner drives, the expert labels every state it reaches.
#
# After the expert's collection, the two models' chains run side by side, each with one torch
# thread and one collection worker (logs: runs/reproduce_{nmr,planar}.log): on two cores, two
# one-thread training runs make about 1.6 times the progress of one two-thread run.
set -euo pipefail
cd "$(dirname "$0")/.."
mix="--hills-fraction 0.5 --hard-fraction 0.5"
nmr collect --out data/nmr-train-mix --episodes 72 --town-seeds train --seed 0 $mix
nmr collect --out data/nmr-val-mix --episodes 6 --town-seeds val --seed 1 $mix
mkdir -p runs
resume() { [ -f "runs/train/$1/last.pt" ] && echo --resume || true; }
chain() {
  local model=$1
  export OMP_NUM_THREADS=1
  [ -f "runs/train/$model-mix/model.pt" ] ||
    nmr train --model "$model" --seed 1 --run-name "$model-mix" --threads 1 $(resume "$model-mix")
  [ -f "runs/ckpt/$model-mix.pt" ] ||
    nmr calibrate --ckpt "runs/train/$model-mix/model.pt" --out "runs/ckpt/$model-mix.pt"
  nmr dagger --model "$model" --rounds 1 --init "runs/ckpt/$model-mix.pt" --no-bench \
    --workers 1 --threads 1
  cp "runs/dagger/$model-r1.pt" "nmr_agent/checkpoints/$model.pt"
}
chain nmr > runs/reproduce_nmr.log 2>&1 &
nmr_chain=$!
chain planar > runs/reproduce_planar.log 2>&1 &
planar_chain=$!
failed=0
wait "$nmr_chain" || { failed=1; echo "the NMR chain failed: runs/reproduce_nmr.log" >&2; }
wait "$planar_chain" || { failed=1; echo "the planar chain failed: runs/reproduce_planar.log" >&2; }
exit "$failed"
