"""``shaprl validate``: train what the surrogate recommends (the paper's Theorem 2, measured).

The paper checks its SHAP-guided selection by looking up the sampled configurations nearest to the
predicted best and worst (its Table 2); it never trains them. Here each selected configuration of
an analysis (``<analysis>/summary.json``: best and worst, pooled and per algorithm) is trained for
real in every task x direction it was selected for, beside its comparison arms, through the
sweep's own trial machinery. Validation trials are rows of the results schema with
``row_kind = "validation"``.

- :mod:`~shaprl_ray.validation.plan`: the arms and their trials (the design);
- :mod:`~shaprl_ray.validation.statistics`: the tests and the report (``validation.json``);
- :mod:`~shaprl_ray.validation.run`: the command: plan, train, judge;
- :mod:`~shaprl_ray.validation.output`: ``validation.md``, rendered from ``validation.json``.
"""
