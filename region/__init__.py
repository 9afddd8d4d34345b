"""Equilibria of the equivalent system, their stability, continuation, bifurcations."""

__all__: list[str] = []
