#!/usr/bin/env bash
# Reproduce both shipped checkpoints from an empty machine (README "Reproduce the shipped
# checkpoints"; see there for the time on this project's 2-core CPU machine). Every step
# resumes: rerun the script after an interruption and it goes on where it stopped. The DAgger
# rounds run without their closed-loop checks (--no-bench); `nmr dagger` without it adds them.
set -euo pipefail
cd "$(dirname "$0")/.."
nmr collect --out data/nmr-train-v3 --episodes 144 --town-seeds train --seed 0
nmr collect --out data/nmr-val-v2 --episodes 10 --town-seeds val --seed 1
resume() { [ -f "runs/train/$1/last.pt" ] && echo --resume || true; }
for model in nmr planar; do
  [ -f "runs/train/$model-v4/model.pt" ] ||
    nmr train --model "$model" --seed 1 --precision bf16 --run-name "$model-v4" $(resume "$model-v4")
  [ -f "runs/ckpt/$model-v4.pt" ] ||
    nmr calibrate --ckpt "runs/train/$model-v4/model.pt" --out "runs/ckpt/$model-v4.pt"
  nmr dagger --model "$model" --rounds 1 --init "runs/ckpt/$model-v4.pt" --no-bench
  cp "runs/dagger/$model-r1.pt" "nmr_agent/checkpoints/$model.pt"
done
