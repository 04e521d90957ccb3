"""Tuner of sdre-tune: search spaces, objectives and samplers over the diagonal Q/R weights.

Built in the "Tuner" issue; it knows Optuna and ``sim_core``, nothing of HTTP.
"""
