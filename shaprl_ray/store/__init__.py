"""The results schema, the results store (a study's output folder) and importers of other studies."""
