"""MPC steering and brake controllers that use the stability region as a constraint set.

Nothing is implemented here yet: the controllers come after the stability region
(see the project's issues). The subpackage exists so the installed layout is final.
"""

__all__: list[str] = []
