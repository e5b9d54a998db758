"""Default locations, relative to the working directory: the datasets a run reads, where runs go.

A light module (no torch, no pybullet) so that the CLI's option defaults and
:class:`nmr_agent.training.train.TrainConfig` share one value.
"""

#: The expert's training split of both shipped files and of their DAgger round: the rolling and
#: Hills training towns and the hard protocol's events (``scripts/reproduce.sh``).
TRAIN_DATA = "data/nmr-train-mix"
#: The validation split (other town seeds), read by ``nmr train`` and ``nmr eval``.
VAL_DATA = "data/nmr-val-mix"
#: The directory of ``nmr train``'s run directories.
TRAIN_RUNS = "runs/train"
