"""``scripts/reproduce.sh`` with a stub ``nmr``: its steps, the side-by-side chains, failures."""

import os
import shutil
import stat
import subprocess
from pathlib import Path

ROOT = Path(__file__).parents[1]

#: Records each call with its OMP_NUM_THREADS and writes the file the step would make; the
#: model named by $FAIL fails in its DAgger round.
STUB = r"""#!/usr/bin/env bash
echo "$* OMP=${OMP_NUM_THREADS:-unset}" >> calls.log
arg() { echo " $* " | sed "s/.* $1 \([^ ]*\) .*/\1/"; }
case "$1" in
  train) echo "start $(arg --model "$@")" >> spans.log; sleep 0.5
         run="runs/train/$(arg --run-name "$@")"; mkdir -p "$run"; touch "$run/model.pt"
         echo "end $(arg --model "$@")" >> spans.log ;;
  calibrate) mkdir -p runs/ckpt; touch "$(arg --out "$@")" ;;
  dagger) m=$(arg --model "$@"); [ "$m" = "${FAIL:-}" ] && exit 3
          out=runs/dagger; case " $* " in *" --out "*) out=$(arg --out "$@");; esac
          mkdir -p "$out"; echo "$m $out" > "$out/$m-r1.pt" ;;
esac
"""


def _run(tmp_path: Path, fail: str = "") -> subprocess.CompletedProcess:
    (tmp_path / "scripts").mkdir(exist_ok=True)
    (tmp_path / "nmr_agent" / "checkpoints").mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "scripts" / "reproduce.sh", tmp_path / "scripts")
    stub = tmp_path / "bin" / "nmr"
    stub.parent.mkdir(exist_ok=True)
    stub.write_text(STUB)
    stub.chmod(stub.stat().st_mode | stat.S_IEXEC)
    env = {**os.environ, "PATH": f"{stub.parent}:{os.environ['PATH']}", "FAIL": fail}
    env.pop("OMP_NUM_THREADS", None)
    return subprocess.run(["bash", "scripts/reproduce.sh"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=60)  # fmt: skip


def test_both_chains_run_side_by_side_with_one_thread_each(tmp_path):
    result = _run(tmp_path)
    assert result.returncode == 0, result.stderr
    calls = (tmp_path / "calls.log").read_text().splitlines()
    assert calls[0].startswith("collect --out data/nmr-train-mix") and calls[0].endswith("unset")
    assert calls[1].startswith("collect --out data/nmr-val-mix")
    mix = "--hills-fraction 0.5 --hard-fraction 0.5"
    assert mix in calls[0] and mix in calls[1]  # the Hills towns and the hard protocol's events
    for model in ("nmr", "planar"):
        mine = [c for c in calls[2:] if f"--model {model} " in c or f"train/{model}-" in c]
        assert [c.split()[0] for c in mine] == ["train", "calibrate", "dagger"]
        assert all(c.endswith("OMP=1") for c in mine)
        # nmr train's defaults are the recipe: the path head from the start, no override.
        assert "--threads 1" in mine[0] and "--set" not in mine[0] and "--max-steps" not in mine[0]
        assert f"--init runs/ckpt/{model}-mix.pt" in mine[2]
        assert "--workers 1 --threads 1" in mine[2] and "--episodes" not in mine[2]
        shipped = tmp_path / "nmr_agent" / "checkpoints" / f"{model}.pt"
        assert shipped.read_text().split() == [model, "runs/dagger"]
    spans = [line.split()[0] for line in (tmp_path / "spans.log").read_text().splitlines()]
    assert spans[:2] == ["start", "start"]  # the two chains' trainings overlap
    # A rerun skips the finished trainings and calibrations (the stages resume).
    _run(tmp_path)
    again = (tmp_path / "calls.log").read_text().splitlines()[len(calls) :]
    assert sorted(c.split()[0] for c in again) == ["collect"] * 2 + ["dagger"] * 2


def test_a_failing_chain_fails_the_script_and_is_named(tmp_path):
    result = _run(tmp_path, fail="planar")
    assert result.returncode == 1
    assert "the planar chain failed: runs/reproduce_planar.log" in result.stderr
    assert (tmp_path / "nmr_agent" / "checkpoints" / "nmr.pt").is_file()
    assert not (tmp_path / "nmr_agent" / "checkpoints" / "planar.pt").exists()
