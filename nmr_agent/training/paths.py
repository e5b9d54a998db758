"""Default locations, relative to the working directory: the datasets a run reads, where runs go.

A light module (no torch, no pybullet) so that the CLI's option defaults and
:class:`nmr_agent.training.train.TrainConfig` share one value.
"""

#: The expert's training split both shipped files were trained on (``nmr collect --episodes
#: 144``); the shipped NMR file also on its DAgger round (``nmr dagger``).
TRAIN_DATA = "data/nmr-train-v3"
#: The validation split (other town seeds), read by ``nmr train`` and ``nmr eval``.
VAL_DATA = "data/nmr-val-v2"
#: The directory of ``nmr train``'s run directories.
TRAIN_RUNS = "runs/train"
