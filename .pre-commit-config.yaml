# pre-commit hooks, as Gymnasium and CleanRL run them: `pre-commit install` once, then every commit
# is linted, formatted and type-checked. Hooks come from PyPI (pinned to the versions `make` installs),
# so they need no access to GitHub. `make lint` runs the same checks on the whole tree.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --fix
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: ruff format
        language: python
        additional_dependencies: ["ruff==0.17.7"]
        types_or: [python, pyi]
      - id: codespell
        name: codespell
        entry: codespell
        language: python
        additional_dependencies: ["codespell==2.4.3"]
        types_or: [python, markdown, toml, yaml]
      - id: check-toml
        name: check toml
        entry: check-toml
        language: python
        additional_dependencies: ["pre-commit-hooks==5.0.0"]
        types: [toml]
      - id: check-yaml
        name: check yaml
        entry: check-yaml
        language: python
        additional_dependencies: ["pre-commit-hooks==5.0.0"]
        types: [yaml]
      - id: mypy
        name: mypy
        # the project's own venv: mypy needs the installed libraries to check calls into them
        entry: .venv/bin/mypy
        language: system
        types: [python]
        pass_filenames: false
