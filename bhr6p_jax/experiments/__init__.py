"""Experiments: batched simulations that return data and never draw.

An experiment builds its worlds (terrains, controllers, parameters), runs them through compiled
rollouts of :mod:`bhr6p_jax.sim` and returns the metrics and traces: :mod:`.reproduce` the
paper's four experiments, :mod:`.envelope` the robustness envelope (per axis, the largest
disturbance a controller survives).  The command line writes what they return into results
folders; :mod:`bhr6p_jax.report` reads folders and results and draws them.
"""
