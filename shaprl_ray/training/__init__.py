"""Training: one trial top to bottom, the Ray Tune sweep of a plan, and S(theta) of a policy."""
