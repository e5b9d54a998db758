"""Default locations, relative to the working directory: the datasets a run reads, where runs go.

A light module (no torch, no pybullet) so that the CLI's option defaults and
:class:`nmr_agent.training.train.TrainConfig` share one value.
"""

#: The training split the shipped pair was trained on (``nmr collect --episodes 144``).
TRAIN_DATA = "data/nmr-train-v1"
#: The validation split (other town seeds), read by ``nmr train`` and ``nmr eval``.
VAL_DATA = "data/nmr-val-v0"
#: The directory of ``nmr train``'s run directories.
TRAIN_RUNS = "runs/train"
