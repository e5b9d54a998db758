"""The NMR agent: the models, their training, the closed-loop drivers, their evaluation, the CLI.

* :mod:`nmr_agent.model`: the NMR model and the planar baseline (config, ResNet, encoder,
  attention field, projection, declarative layer, checkpoints);
* :mod:`nmr_agent.training`: datasets as training samples, query sampling, losses, the training
  loop, mixed precision, calibration;
* :mod:`nmr_agent.driving`: the closed-loop learned agent (queries, planner, PID controller) and
  the registry of drivers;
* :mod:`nmr_agent.evaluation`: offline metrics, the closed-loop benchmark, results, figures,
  videos;
* :mod:`nmr_agent.perf` and :mod:`nmr_agent.cli` (``nmr``).
"""
