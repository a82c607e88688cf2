"""Plots and reports; matplotlib comes through :mod:`bhr6p_jax.plotting`, which the tuner uses too."""
