"""The platform's traversal order over its picking points: a travelling-salesman problem on a few dozen points.

* :mod:`~multipick.planners.route.instances`: random instances, CSV files, distances, lengths, navigation times;
  open routes through a zero-cost dummy node.
* :mod:`~multipick.planners.route.genetic`: the source paper's genetic algorithm baseline.
* :mod:`~multipick.planners.route.local_search`: 2-opt, Or-opt and an iterated local search.
* :mod:`~multipick.planners.route.constructive`: the learned constructive policy (attention encoder, pointer decoder).
* :mod:`~multipick.planners.route.training`: its training with REINFORCE and the shared POMO baseline.
* :mod:`~multipick.planners.route.solver`: our planner (policy, then local search) and nearest neighbour.
* :mod:`~multipick.planners.route.exact`: the reference: a proven optimum from an integer program.

The package depends on numpy, torch and scipy only. ``multipick route`` (``runners/route.py``) compares them.
"""
