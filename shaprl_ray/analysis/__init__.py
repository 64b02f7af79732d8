"""The analysis: targets, surrogates, SHAP explanations and selections, written to ``summary.json``.

It reads datasets through :mod:`shaprl_ray.store` and never imports the training side (torch,
Stable-Baselines3, the engines): a test keeps it so. It computes and never renders:
:mod:`shaprl_ray.report` presents what it writes.
"""
