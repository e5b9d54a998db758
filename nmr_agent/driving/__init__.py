"""Closed-loop driving: the learned agent, its queries, planner and PID controller; the registry."""
