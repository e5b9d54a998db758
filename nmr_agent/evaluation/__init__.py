"""Evaluation: offline metrics, the closed-loop benchmark and results table, figures, videos."""
