# The checks .ci/run makes before the tests, as local hooks on the project's own .venv
# (`make .venv/.installed .venv/.docs-installed` first): nothing is fetched but PyPI's
# pre-commit itself. Set up once: `.venv/bin/pip install pre-commit &&
# .venv/bin/pre-commit install` (both hook types below).
# The type check and the docs build read the whole project, so they ignore file names;
# the docs build (about 20 s) runs on push only.
default_install_hook_types: [pre-commit, pre-push]
repos:
  - repo: local
    hooks:
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types_or: [python, pyi]
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (pyproject.toml's packages)
        entry: .venv/bin/mypy
        language: system
        types_or: [python, pyi, toml]
        pass_filenames: false
      - id: docs
        name: sphinx-build -W (docs/_build/html)
        entry: .venv/bin/sphinx-build -W --keep-going -q -b html docs docs/_build/html
        language: system
        files: ^(docs/|taskgraph/|kernels/|profiles/|sim_tasks/|pyproject\.toml$)
        pass_filenames: false
        stages: [pre-push, manual]
