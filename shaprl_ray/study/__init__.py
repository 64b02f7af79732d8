"""A study: its description (a TOML/YAML file or a preset), Table 1's search space, and the plan."""
