"""The analysis: targets, surrogates, SHAP explanations, selections and the report.

It reads datasets through :mod:`shaprl_ray.store` and never imports the training side (torch,
Stable-Baselines3, the engines): a test keeps it so.
"""
