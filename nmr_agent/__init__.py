"""The NMR agent: model, training, closed-loop driving, benchmarks and the ``nmr`` CLI."""
